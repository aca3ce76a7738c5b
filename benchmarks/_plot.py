"""matplotlib for the benchmarks that draw, or one clear line where it is not installed."""


def pyplot():
    """`matplotlib.pyplot` on the Agg backend. Exits with a one-line message where matplotlib is
    not installed (colour-science then stands a mock in for it, on which drawing fails later)."""
    try:
        import matplotlib
    except ImportError:
        matplotlib = None
    if getattr(matplotlib, "__file__", None) is None:
        raise SystemExit(
            "this benchmark draws with matplotlib, which is not installed: pip install -e '.[bench]'"
        )
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
