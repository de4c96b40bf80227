"""The apps layer: every Hydra entry point (``run_*``), the demo and the benchmark adapters.

Each module turns a composed config (``configs/NAME.yaml``) into calls of typed library
functions and writes what the command prints; nothing below this layer reads a config
(docs/ARCHITECTURE.md §2–3).  ``hvnet <command>`` (:mod:`hvnet.cli`) imports the module of
its command only when that command runs.
"""
