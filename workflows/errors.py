"""The error of every bad input of the workflows layer: :class:`SceneError`, and
:func:`scene_error`, the one way to build it for a ``section.key`` and its value.

A scene, workflow, calibration or material file, a ``--set`` item, an option or an output path
that cannot be used is refused before any work starts with a :class:`SceneError` (a
``ValueError``): its message names the file, the ``section.key`` (or option) and the offending
value, and the command line turns it into exit status 2.
"""

from __future__ import annotations

__all__ = ["SceneError", "scene_error"]


class SceneError(ValueError):
    """An invalid scene file. ``path`` (file or ``None``), ``key`` (``section.key`` or ``None``) and
    ``value`` are attributes; the message names all three."""

    def __init__(self, message, *, path=None, key=None, value=None):
        self.path, self.key, self.value = path, key, value
        self.reason = message
        super().__init__(f"{path}: {message}" if path else message)


def scene_error(path, key, value, msg) -> SceneError:
    """The :class:`SceneError` of ``value`` at ``key`` in the file ``path``.

    Parameters
    ----------
    path : path-like or None
        The file (``None``: a dict, or an option of the command line).
    key : str or None
        ``section.key`` (or an option, ``-o``); ``None`` for a problem of the whole file.
    value
        The offending value, as written.
    msg : str
        What is wrong with it; the message is ``"key: msg"`` (``msg`` alone without a key).

    Returns
    -------
    SceneError
        To be raised by the caller (``raise scene_error(...)``), so that the traceback ends there.

    Examples
    --------
    >>> str(scene_error(None, "scene.n_particles", -1, "must be >= 2, got -1"))
    'scene.n_particles: must be >= 2, got -1'
    """
    return SceneError(f"{key}: {msg}" if key else msg, path=path, key=key, value=value)
