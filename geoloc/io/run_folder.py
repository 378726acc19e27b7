"""Output folders that hold one run, whole: checked before any work, written aside, swapped in at the end.

Policy (``geoloc track|smooth|compare|register --out OUT``):

- ``OUT`` must be absent, an empty folder, or the output folder of an earlier geoloc run (it has the manifest
  ``geoloc_run.json``); anything else (a file, a folder of other files) is refused before any work, as are
  folders that cannot be written.
- The run writes into a staging folder beside ``OUT`` (``.OUT.staging-*``). Only when everything is written does
  the manifest go in and the staging folder replace ``OUT`` (two renames). A run that fails, at any point, leaves
  ``OUT`` as it was (the previous run's outputs whole) and removes its staging folder.
- So ``OUT`` never mixes the files of two runs: a rerun with fewer estimators leaves no old trajectories behind.

The manifest lists the files of the run, the command and the time.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from geoloc.io.atomic import _UMASK, write_json_atomic

__all__ = ["MANIFEST", "OutputFolderError", "OutputFolder", "output_folder"]

#: the file that marks a folder as the output of one geoloc run
MANIFEST = "geoloc_run.json"


class OutputFolderError(ValueError):
    """An output folder that cannot take a run's results (named, with the reason and what to do)."""


class OutputFolder:
    """The output folder of one run (see the module docstring for the policy).

    Args:
        path: the folder the results go to (``--out``).
        command: what made them (recorded in the manifest).

    Raises:
        OutputFolderError: ``path`` is a file, a folder that is not an earlier run's output and not empty, or
            cannot be written (checked now, before any work).
    """

    def __init__(self, path: str | os.PathLike, command: str):
        self.path = Path(path)
        self.command = command
        self._check()
        parent = self.path.absolute().parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.staging = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.staging-", dir=parent))
        except OSError as e:
            raise OutputFolderError(f"--out {self.path}: cannot create a folder in {parent}: {e.strerror}") from e
        os.chmod(self.staging, 0o777 & ~_UMASK)  # mkdtemp makes 0700; the mode a plain mkdir would give
        self.committed = False

    def _check(self) -> None:
        p = self.path
        if p.exists() and not p.is_dir():
            raise OutputFolderError(f"--out {p}: exists and is not a folder; name a new folder")
        if p.is_dir():
            entries = [e for e in p.iterdir() if e.name != MANIFEST]
            if entries and not (p / MANIFEST).is_file():
                raise OutputFolderError(
                    f"--out {p}: a folder with {len(entries)} entries that is not a geoloc output folder (no "
                    f"{MANIFEST}); geoloc replaces only its own outputs: name a new or empty folder"
                )
            if not os.access(p, os.W_OK | os.X_OK):
                raise OutputFolderError(f"--out {p}: the folder is not writable")
        parent = p.absolute().parent
        while not parent.exists():
            parent = parent.parent
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputFolderError(f"--out {p}: cannot write in {parent} (permission denied)")

    def commit(self, extra: Mapping[str, Any] | None = None) -> Path:
        """Writes the manifest and puts the staging folder in place of ``path`` (the previous run's removed).

        Returns:
            ``path``.
        """
        files = sorted(str(f.relative_to(self.staging)) for f in self.staging.rglob("*") if f.is_file())
        manifest = {
            "command": self.command,
            "finished_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "files": files,
            **(extra or {}),
        }
        write_json_atomic(self.staging / MANIFEST, manifest)
        old = None
        if self.path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.old-", dir=self.staging.parent))
            os.replace(self.path, old / self.path.name)
        try:
            os.replace(self.staging, self.path)
        except OSError:
            if old is not None:  # put the previous run back
                os.replace(old / self.path.name, self.path)
            raise
        finally:
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        self.committed = True
        return self.path

    def abort(self) -> None:
        """Removes the staging folder (``path`` untouched)."""
        shutil.rmtree(self.staging, ignore_errors=True)


@contextlib.contextmanager
def output_folder(path: str | os.PathLike, command: str) -> Iterator[OutputFolder]:
    """An :class:`OutputFolder` whose staging folder is removed if the block raises or does not commit."""
    folder = OutputFolder(path, command)
    try:
        yield folder
    finally:
        if not folder.committed:
            folder.abort()
