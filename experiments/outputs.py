"""Where the scripts write: the checks every ``--out`` option passes before any work starts.

Folder outputs (``evaluate.py``, ``evaluate.py maps``, ``evaluate.py reproduce``) and file outputs
(``evaluate.py animate``) are checked by :func:`check_out`, from the configs' ``__post_init__``, so that a
bad path is refused at once with a ``ValueError`` naming the option, not after minutes of rendering.
"""

from __future__ import annotations

from pathlib import Path


def check_out(name: str, path, kind: str, suffix: str | None = None) -> Path:
    """``path`` as a ``Path``, or ``ValueError`` naming the option ``name`` if it cannot be written as ``kind``.

    Parameters
    ----------
    name : str
        The option, for the message (``"--out"``).
    path : str or Path
        The output path.
    kind : ``"folder"`` or ``"file"``
        A folder (created later if missing): refused when it is empty or ``"."`` (spell out the current
        folder if that is meant) or an existing file. A file: refused when it is empty, an existing
        folder, or, with ``suffix`` (e.g. ``".gif"``), has another suffix.
    suffix : str, optional
        The file's required suffix (case-insensitive).

    Returns
    -------
    Path
        ``path``, unchanged. The check reads the file system but changes nothing; an ancestor that is a
        file is refused too.
    """
    if kind not in ("folder", "file"):
        raise ValueError(f"kind must be 'folder' or 'file', got {kind!r}")
    if not isinstance(path, (str, Path)):
        raise ValueError(f"{name} must be a path, got {path!r}")
    text = str(path)
    p = Path(path)
    if text.strip() in ("", "."):
        raise ValueError(f"{name} {text!r} names no {kind}; give one explicitly "
                         + ("(the current folder too, by its path)" if kind == "folder" else ""))
    for parent in (p, *p.parents) if kind == "folder" else p.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{name} {text!r} is not writable as a {kind}: {str(parent)!r} is an existing file")
    if kind == "file":
        if p.is_dir() or text.endswith(("/", "\\")):
            raise ValueError(f"{name} {text!r} is a folder; it must name a file"
                             + (f" ending in {suffix}" if suffix else ""))
        if suffix is not None and p.suffix.lower() != suffix.lower():
            raise ValueError(f"{name} {text!r} must end in {suffix}, got {p.suffix or 'no suffix'!r}")
    return p
