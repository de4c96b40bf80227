"""Common utilities: the bottom layer (docs/ARCHITECTURE.md §2), numpy and the standard library only.

:mod:`~hvnet.common.checks` (boundary checks naming the argument, the from-mapping validator),
:mod:`~hvnet.common.io` (atomic writes), :mod:`~hvnet.common.jsonio` (strict JSON), :mod:`~hvnet.common.plain`
(config / numpy values → plain Python), :mod:`~hvnet.common.tables` (Markdown
tables and number formatting), :mod:`~hvnet.common.machine` (the machine a number
was measured on), :mod:`~hvnet.common.config` (the one loader of packaged configs).
Nothing here imports torch, hydra or any other hvnet package.
"""
