"""The SBT `.ray` tokenizer, with line and column on every token."""

import dataclasses
import re
from pathlib import Path

import jax.numpy as jnp


class SceneError(ValueError):
    """A malformed scene file; the message starts with `file:line:col:`."""


@dataclasses.dataclass(frozen=True)
class Token:
    kind: str  # "word", "string", "number", "punct", "end"
    value: str | float
    line: int
    col: int

    def describe(self) -> str:
        if self.kind == "end":
            return "the end of the file"
        if self.kind == "string":
            return f'"{self.value}"'
        return f"'{self.value}'" if self.kind != "number" else f"the number {self.text}"

    @property
    def text(self) -> str:
        return str(self.value)


_SPACE = re.compile(r"[ \t\r\n\f\v]+")
_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*")
_NUMBER = re.compile(r"[0-9.\-][0-9.\-e]*")
_FLOAT = re.compile(r"-?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:e-?[0-9]+)?\Z")
_PUNCT = set("(){},=;")


def tokenize(text: str, source: str | Path) -> list[Token]:
    """Split `text` into tokens; raises SceneError for characters the format does not allow."""
    tokens: list[Token] = []
    pos, line, line_start, n = 0, 1, 0, len(text)

    def error(message: str, at: int) -> SceneError:
        return SceneError(f"{source}:{line}:{at - line_start + 1}: {message}")

    while pos < n:
        ch = text[pos]
        if ch in " \t\r\n\f\v":
            end = _SPACE.match(text, pos).end()
            for i in range(pos, end):
                if text[i] == "\n":
                    line, line_start = line + 1, i + 1
            pos = end
            continue
        col = pos - line_start + 1
        if text.startswith("//", pos):
            end = text.find("\n", pos)
            pos = n if end < 0 else end
            continue
        if text.startswith("/*", pos):
            end = text.find("*/", pos + 2)
            if end < 0:
                raise error("unterminated /* comment", pos)
            for i in range(pos, end):
                if text[i] == "\n":
                    line, line_start = line + 1, i + 1
            pos = end + 2
            continue
        if ch in _PUNCT:
            tokens.append(Token("punct", ch, line, col))
            pos += 1
        elif ch == '"':
            end = pos + 1
            while end < n and text[end] not in '"\n':
                end += 1
            if end >= n or text[end] != '"':
                raise error("unterminated string", pos)
            tokens.append(Token("string", text[pos + 1 : end], line, col))
            pos = end + 1
        elif m := _WORD.match(text, pos):
            tokens.append(Token("word", m.group(), line, col))
            pos = m.end()
        elif m := _NUMBER.match(text, pos):
            raw = m.group()
            if not _FLOAT.match(raw):
                raise error(f"malformed number '{raw}'", pos)
            value = float(raw)
            dtype = jnp.result_type(float)  # the precision the scene is built in
            if not abs(value) <= float(jnp.finfo(dtype).max):
                raise error(f"number '{raw}' is out of range for {jnp.dtype(dtype).name}", pos)
            tokens.append(Token("number", value, line, col))
            pos = m.end()
        elif ch == "/":
            raise error("a lone '/' (comments are // or /* */)", pos)
        else:
            raise error(f"unexpected character {ch!r}", pos)
    tokens.append(Token("end", "", line, pos - line_start + 1))
    return tokens
