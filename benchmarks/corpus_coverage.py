"""How much of the SBT corpus loads, and why the rest is refused.

python benchmarks/corpus_coverage.py   (needs ../shared/scenes/sbt)
"""

import collections
import re
from pathlib import Path

import raytrace_jax as rt

SBT = Path(__file__).resolve().parents[2] / "shared" / "scenes" / "sbt"


def main():
    rows = re.findall(
        r"^\| `(.+?)` \|.*\| (standard|ext:\S+) \|", (SBT / "SOURCES.md").read_text(), re.M
    )
    loaded, refused = [], collections.Counter()
    for name, _ in rows:
        try:
            rt.load_scene(SBT / name, width=16)
            loaded.append(name)
        except rt.SceneError as e:
            message = str(e).split(": ", 1)[1]
            if "texture file" in message:
                message = "a texture image is absent"
            elif "not found" in message:
                message = "a mesh file is absent"
            refused[message[:90]] += 1
    print(f"{len(rows)} files: {len(loaded)} load, {sum(refused.values())} refused")
    for message, count in refused.most_common():
        print(f"{count:4d}  {message}")


if __name__ == "__main__":
    main()
