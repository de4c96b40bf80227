"""`python -m hvnet ...` is the same as the `hvnet` console script (needed by torchrun)."""

from hvnet.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
