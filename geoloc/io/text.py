"""Reading text files as UTF-8, with errors that say which file, where, and how to fix the encoding.

Every reader of a text format (CSV, TUM, KITTI text files, JSON) reads through :func:`read_text` or
:func:`read_lines`: the file is UTF-8, with or without a byte-order mark. A UTF-16 or UTF-32 file (with a
byte-order mark, or recognised by its NUL bytes) and a byte that is not UTF-8 raise
:class:`TextEncodingError`, a ``ValueError`` whose one-line message starts with the file path and says how to
convert the file, e.g. (one line)::

    drive/imu.csv, line 3: byte 0xb0 (column 16) is not valid UTF-8 (invalid start byte); the file looks like
    latin-1 (ISO-8859-1), where 0xb0 is '°': convert it with iconv -f latin1 -t utf-8 drive/imu.csv >
    drive/imu.csv.utf8 (or save it as UTF-8 in an editor)
"""

from __future__ import annotations

import codecs
import os
import re
import shlex
from pathlib import Path

__all__ = ["TextEncodingError", "read_text", "read_lines"]

# Longest first: the UTF-32 LE mark starts with the UTF-16 LE one.
_BOMS = (
    (codecs.BOM_UTF32_LE, "UTF-32 LE", "UTF-32"),
    (codecs.BOM_UTF32_BE, "UTF-32 BE", "UTF-32"),
    (codecs.BOM_UTF16_LE, "UTF-16 LE", "UTF-16"),
    (codecs.BOM_UTF16_BE, "UTF-16 BE", "UTF-16"),
)
_SNIFF_BYTES = 4096  # how much of a file the NUL-pattern test looks at
_LINE_BREAK = re.compile(rb"\r\n|\r|\n")
_NON_ASCII_CHAR = re.compile("[^\x00-\x7f\ufffd]")  # a character that UTF-8 decoded, other than the replacement


class TextEncodingError(ValueError):
    """A text file that is not UTF-8; the message names the file (and line) and how to convert it."""


def read_text(path: str | os.PathLike, what: str = "") -> str:
    """Reads a UTF-8 text file (a UTF-8 byte-order mark is dropped), with universal newlines.

    Like ``Path.read_text()``: ``\\r\\n`` and ``\\r`` become ``\\n``, so line numbers are those of
    ``str.splitlines()`` and of iterating over the file.

    Args:
        path: the file.
        what: what the file should hold (e.g. ``"TUM trajectory"``), for the message of an encoding error.

    Returns:
        The text.

    Raises:
        FileNotFoundError, OSError: the file cannot be read.
        TextEncodingError: (a ``ValueError``) the file is UTF-16 or UTF-32, or has a byte that is not UTF-8; the
            message names the file, the encoding found, the line and column of the bad byte, and how to convert.
    """
    path = Path(path)
    data = path.read_bytes()
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8) :]
    else:
        _check_wide_encoding(path, data, what)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise TextEncodingError(_bad_byte_message(path, data, e, what)) from None
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def read_lines(path: str | os.PathLike, what: str = "") -> list[str]:
    """The lines of a UTF-8 text file without their line breaks, as iterating over the opened file gives them.

    Lines end at ``\\n``, ``\\r\\n`` or ``\\r`` only (unlike ``str.splitlines()``, which also splits at form feeds
    and other separators); line ``i`` of the list is line ``i + 1`` of the file.

    Args:
        path: the file.
        what: see :func:`read_text`.

    Raises:
        FileNotFoundError, OSError, TextEncodingError: see :func:`read_text`.
    """
    text = read_text(path, what)
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the break that ends the last line does not start another
    return lines


def _convert_hint(path: Path, source: str) -> str:
    p = shlex.quote(str(path))
    return f"convert it with iconv -f {source} -t utf-8 {p} > {p}.utf8 (or save it as UTF-8 in an editor)"


def _subject(what: str) -> str:
    return f"this {what} file" if what else "the file"


def _check_wide_encoding(path: Path, data: bytes, what: str) -> None:
    """Raises TextEncodingError for a UTF-16/UTF-32 byte-order mark, or NUL bytes laid out as in UTF-16/32 text."""
    for bom, name, source in _BOMS:
        if data.startswith(bom):
            raise TextEncodingError(
                f"{path}: {_subject(what)} is {name} (it starts with a {source} byte-order mark), not UTF-8; "
                + _convert_hint(path, source)
            )
    head = data[:_SNIFF_BYTES]
    if b"\x00" not in head:
        return
    # ASCII text in UTF-16 LE has a NUL at every odd offset and none at the even ones (BE: the reverse); UTF-32 LE
    # has NULs at offsets 1, 2, 3 of every 4 (BE: 0, 1, 2).
    n = len(head) - len(head) % 4
    if n < 4:
        return
    nul = [head[k:n:4].count(0) / (n // 4) for k in range(4)]
    found = None
    if min(nul[1], nul[2], nul[3]) > 0.9 and nul[0] < 0.1:
        found = "UTF-32LE"
    elif min(nul[0], nul[1], nul[2]) > 0.9 and nul[3] < 0.1:
        found = "UTF-32BE"
    elif (nul[1] + nul[3]) / 2 > 0.5 and (nul[0] + nul[2]) / 2 < 0.1:
        found = "UTF-16LE"
    elif (nul[0] + nul[2]) / 2 > 0.5 and (nul[1] + nul[3]) / 2 < 0.1:
        found = "UTF-16BE"
    if found is not None:
        raise TextEncodingError(
            f"{path}: {_subject(what)} looks like {found[:-2]} {found[-2:]} without a byte-order mark (NUL "
            f"bytes between the characters), not UTF-8; " + _convert_hint(path, found)
        )


def _bad_byte_message(path: Path, data: bytes, e: UnicodeDecodeError, what: str) -> str:
    """``<path>, line <n>: byte 0x.. (column <c>) is not valid UTF-8 (...); <likely encoding and how to convert>``."""
    breaks = list(_LINE_BREAK.finditer(data, 0, e.start))
    line = len(breaks) + 1
    line_start = breaks[-1].end() if breaks else 0
    column = len(data[line_start : e.start].decode("utf-8")) + 1  # everything before e.start decodes
    byte = data[e.start]
    head = f"{path}, line {line}: byte 0x{byte:02x} (column {column}) is not valid UTF-8 ({e.reason})"
    subject = _subject(what)
    if _NON_ASCII_CHAR.search(data.decode("utf-8", errors="replace")):
        # Valid UTF-8 elsewhere: converting the whole file would garble that; the bad bytes need fixing by hand.
        return (
            f"{head}; {subject} mixes UTF-8 with another encoding (latin-1 or cp1252, where 0x{byte:02x} is "
            f"{bytes([byte]).decode('latin-1')!r}?): retype the character in an editor and save the file as UTF-8"
        )
    try:
        data.decode("cp1252")
    except UnicodeDecodeError:
        return f"{head}; {subject} is in an unknown encoding: {_convert_hint(path, '<its encoding>')}"
    if any(0x80 <= b <= 0x9F for b in data):
        # Bytes 0x80-0x9f are control codes in latin-1 but printable in Windows-1252 (e.g. 0x80 is the euro sign).
        name, source, char = "Windows-1252 (cp1252, latin-1 with extras)", "cp1252", bytes([byte]).decode("cp1252")
    else:
        name, source, char = "latin-1 (ISO-8859-1)", "latin1", bytes([byte]).decode("latin-1")
    return f"{head}; {subject} looks like {name}, where 0x{byte:02x} is {char!r}: {_convert_hint(path, source)}"
