"""The registry of lab file readers and format detection.

A reader is a module (or any object) with ``detect(path) -> bool`` (cheap: looks at the name and
the first bytes) and ``read(path) -> Recording`` (raises :class:`LabDataError` naming the file).
Adding a format is one module plus one :func:`register` call (or one entry below).
"""
from pathlib import Path

from ankle_estimator.labdata import c3dfile, opensim, xsens
from ankle_estimator.labdata.recording import LabDataError, Recording

#: format name -> reader; detection tries them in this order
READERS = {'c3d': c3dfile, 'opensim': opensim, 'xsens': xsens}


def register(name: str, reader) -> None:
    """Add (or replace) the reader of format ``name``."""
    READERS[name] = reader


def detect_format(path: Path) -> str:
    """The name of the first reader that recognises ``path``; LabDataError if none does."""
    if not path.is_file():
        raise LabDataError(f'{path}: no such file')
    for name, reader in READERS.items():
        if reader.detect(path):
            return name
    raise LabDataError(f'{path}: unknown format (readers: {", ".join(READERS)})')


def read(path: Path, fmt: str = 'auto') -> Recording:
    """Read ``path`` with the reader of ``fmt`` (``'auto'``: detected)."""
    name = detect_format(path) if fmt == 'auto' else fmt
    if name not in READERS:
        raise LabDataError(f'{path}: unknown format {name!r} (readers: {", ".join(READERS)})')
    if fmt != 'auto' and not READERS[name].detect(path):
        raise LabDataError(f'{path}: not a {name} file')
    return READERS[name].read(path)
