"""Logging: the ``multisinter`` logger (stdlib :mod:`logging`) and the ``run.log`` of a run folder.

Every module of :mod:`workflows` logs to a child of ``multisinter`` (``multisinter.sweep``,
``multisinter.pipeline``, ...; :func:`get_logger`): progress and status at INFO, a task attempt
that failed at WARNING, a task that failed for good at ERROR with its traceback. Nothing is
printed by the library; the command line (:mod:`workflows.cli`) shows the log on stderr at
``--log-level`` (default INFO, :func:`configure`) and prints only its own summary lines. From
Python, ``logging.basicConfig(level=logging.INFO)`` (or :func:`configure`) shows the same lines.

:func:`run_log` (used by ``multisinter sweep`` / ``multiscale``, i.e. by
:func:`workflows.pipeline.run_workflow_sweep` and :func:`workflows.pipeline.run_multiscale`) writes
``DIR/run.log`` for the duration of a run: everything of ``multisinter`` at INFO and above, and
dask's own logs (``distributed``) at WARNING and above -- a local cluster is started with
``silence_logs=WARNING``, so a worker that died or a task that was lost leaves its trace there.
The file is appended to, so a resumed run adds its lines to those of the first.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from pathlib import Path

__all__ = ["LOGGER", "LEVELS", "SUMMARY", "get_logger", "configure", "run_log", "RUN_LOG"]

LOGGER = "multisinter"
RUN_LOG = "run.log"
LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
DASK_LOGGERS = ("distributed",)
FILE_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def get_logger(name: str | None = None) -> logging.Logger:
    """``multisinter`` or its child ``multisinter.<name>``."""
    return logging.getLogger(f"{LOGGER}.{name}" if name else LOGGER)


class _ConsoleFormatter(logging.Formatter):
    def format(self, record):
        msg = super().format(record)
        return (
            msg
            if record.levelno <= logging.INFO
            else f"{LOGGER}: {record.levelname.lower()}: {msg}"
        )


_CONSOLE_ATTR = "_multisinter_console"


class _StderrHandler(logging.StreamHandler):
    """A StreamHandler on whatever ``sys.stderr`` is when a record is written (pytest and other
    hosts swap it), never a stream closed since."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass


SUMMARY = "multisinter_summary"  # ``extra={SUMMARY: True}``: a line the command line prints itself


def configure(level="INFO", stream=None, summaries=True) -> logging.Handler:
    """Show the ``multisinter`` log on ``stream`` (default stderr) from ``level`` up (a name of
    :data:`LEVELS` or a number); replaces a console handler set up before. ``summaries=False``
    leaves out the lines logged with ``extra={SUMMARY: True}`` (the command line prints those on
    stdout; they still go to ``run.log``). Returns the handler."""
    lv = logging.getLevelName(level.upper()) if isinstance(level, str) else int(level)
    if not isinstance(lv, int):
        raise ValueError(f"log level must be one of {', '.join(LEVELS)}, got {level!r}")
    log = get_logger()
    for h in list(log.handlers):
        if getattr(h, _CONSOLE_ATTR, False):
            log.removeHandler(h)
    h = logging.StreamHandler(stream) if stream is not None else _StderrHandler()
    setattr(h, _CONSOLE_ATTR, True)
    h.setLevel(lv)
    h.setFormatter(_ConsoleFormatter("%(message)s"))
    if not summaries:
        h.addFilter(lambda r: not getattr(r, SUMMARY, False))
    log.addHandler(h)
    log.setLevel(lv)
    return h


@contextlib.contextmanager
def run_log(folder, level=logging.INFO, dask_level=logging.WARNING):
    """Append the log of the run to ``folder/run.log`` while the block runs (module docstring);
    yields the file's path. Nested uses on the same folder write each line once."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = (folder / RUN_LOG).resolve()
    log = get_logger()
    if any(
        isinstance(h, logging.FileHandler) and Path(h.baseFilename) == path for h in log.handlers
    ):
        yield path  # an outer run_log of this folder already writes it
        return
    # two handlers on the one file: distributed.utils.silence_logging_cmgr sets every StreamHandler
    # (FileHandler is one) of the "distributed" logger to its level while a local cluster runs, so
    # a handler shared with it would drop our INFO lines for that time
    fh = logging.FileHandler(path, mode="a", encoding="utf-8")
    fh.setLevel(level)
    fh.setFormatter(logging.Formatter(FILE_FORMAT))
    dask_fh = logging.FileHandler(path, mode="a", encoding="utf-8")
    dask_fh.setLevel(dask_level)
    dask_fh.setFormatter(logging.Formatter(FILE_FORMAT))
    old_level = log.level
    if log.getEffectiveLevel() > level:
        log.setLevel(level)
    log.addHandler(fh)
    dask_logs = [logging.getLogger(n) for n in DASK_LOGGERS]
    for d in dask_logs:
        d.addHandler(dask_fh)
    try:
        yield path
    finally:
        log.removeHandler(fh)
        log.setLevel(old_level)
        for d in dask_logs:
            d.removeHandler(dask_fh)
        fh.close()
        dask_fh.close()
