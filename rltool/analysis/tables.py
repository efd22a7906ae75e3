"""Tables to CSV, Markdown, LaTeX (booktabs), JSON and Parquet, safe to open in a spreadsheet or compile.

CSV cells that a spreadsheet would run as a formula (text starting with ``=``, ``+``, ``-``,
``@``, tab or carriage return, other than a plain number or a lone ``-``) get a leading ``'``.  LaTeX special
characters are escaped.  Dict and list cells become JSON text except in JSON output.
"""

from __future__ import annotations

import difflib
import errno
import json
import math
import os
import shutil
from collections.abc import Callable
from datetime import UTC, date, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rltool.errors import UsageError

FORMATS = ("csv", "md", "latex", "json", "parquet")
FORMAT_ALIASES = {"markdown": "md", "tex": "latex", "pq": "parquet"}
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
_LATEX = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def check_format(fmt: str) -> str:
    """The format name, or a :class:`UsageError` naming the closest valid one."""
    name = FORMAT_ALIASES.get(fmt.lower(), fmt.lower())
    if name in FORMATS:
        return name
    close = difflib.get_close_matches(name, FORMATS, n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    raise UsageError(f"unknown format '{fmt}'{hint} (valid: {', '.join(FORMATS)})")


def jsonable(value: Any) -> Any:
    """A JSON-ready Python value: numpy scalars unwrapped, NaN/NA as None, datetimes as ISO text (naive ones,
    the store's, as UTC: ``+00:00``)."""
    if isinstance(value, np.datetime64):  # .item() of a nanosecond datetime64 is an int
        value = pd.Timestamp(value)
    if value is None or value is pd.NA or value is pd.NaT:
        return None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, datetime | date | pd.Timestamp):
        if isinstance(value, datetime) and value.tzinfo is None:  # the store keeps naive UTC: say so
            value = value.replace(tzinfo=UTC)
        return value.isoformat()
    return value


def _textual(series: pd.Series) -> bool:
    return pd.api.types.is_object_dtype(series) or pd.api.types.is_string_dtype(series)


def flatten(df: pd.DataFrame) -> pd.DataFrame:
    """A copy whose dict/list cells are JSON text, so every cell is a scalar."""
    out = df.copy()
    for col in out.columns:
        if _textual(out[col]):
            out[col] = out[col].map(
                lambda v: json.dumps(jsonable(v), sort_keys=True) if isinstance(v, dict | list | tuple) else v
            )
    return out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


#: Text that starts like a formula but cannot be one: rltool's placeholder for a missing value (an unnamed run).
_NOT_FORMULA = ("-",)


def neutralise(value: Any) -> Any:
    """Prefix ``'`` to text a spreadsheet would evaluate as a formula; numbers, a lone ``-`` (rltool's placeholder
    for a missing value) and other values pass."""
    if (isinstance(value, str) and value.startswith(_FORMULA_START) and value not in _NOT_FORMULA
            and not _is_number(value)):  # fmt: skip
        return "'" + value
    return value


def to_csv(df: pd.DataFrame) -> str:
    """CSV text with formula-like cells neutralised; floats at full precision; times as ISO text in UTC."""
    flat = flatten(df)
    for col in flat.columns:
        if pd.api.types.is_datetime64_any_dtype(flat[col]):  # as JSON writes them: 2026-12-15T08:01:13+00:00
            flat[col] = flat[col].map(jsonable)
        elif _textual(flat[col]):
            flat[col] = flat[col].map(neutralise)
    return flat.to_csv(index=False, lineterminator="\n")


def to_json(df: pd.DataFrame) -> str:
    """A JSON list of row objects; NaN becomes null and nested cells stay nested."""
    records = [{str(k): jsonable(v) for k, v in row.items()} for row in df.to_dict(orient="records")]
    return json.dumps(records, indent=2) + "\n"


def _text(value: Any) -> str:
    """A cell as short text: integers plain, floats to 4 decimals (or 4 significant digits), blanks empty."""
    value = jsonable(value)
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        if value == int(value) and abs(value) < 1e15:
            return str(int(value)) if abs(value) >= 1e4 else f"{value:.1f}"
        if abs(value) >= 1e6 or abs(value) < 1e-3:
            return f"{value:.4g}"
        text = f"{value:.4f}".rstrip("0")
        return text + "0" if text.endswith(".") else text  # -2.99999 reads -3.0, as a whole -3.0 does
    if isinstance(value, dict | list):
        return json.dumps(value, sort_keys=True)
    return str(value)


def _numeric(series: pd.Series) -> bool:
    return pd.api.types.is_numeric_dtype(series) and not pd.api.types.is_bool_dtype(series)


def to_markdown(df: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table; ``|`` in cells escaped, numbers right-aligned."""

    def cell(v: Any) -> str:
        return _text(v).replace("|", "\\|").replace("\n", " ")

    header = "| " + " | ".join(cell(c) for c in df.columns) + " |"
    align = "| " + " | ".join("---:" if _numeric(df[c]) else "---" for c in df.columns) + " |"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join([header, align, *body]) + "\n"


def latex_escape(text: str) -> str:
    """``text`` with LaTeX's special characters escaped."""
    return "".join(_LATEX.get(ch, ch) for ch in text)


def to_latex(df: pd.DataFrame) -> str:
    """A booktabs ``tabular``: toprule, header, midrule, rows, bottomrule; text escaped."""
    spec = "".join("r" if _numeric(df[c]) else "l" for c in df.columns)
    lines = [f"\\begin{{tabular}}{{{spec}}}", "\\toprule"]
    lines.append(" & ".join(latex_escape(str(c)) for c in df.columns) + r" \\")
    lines.append("\\midrule")
    for row in df.itertuples(index=False):
        lines.append(" & ".join(latex_escape(_text(v)) for v in row) + r" \\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


def write_parquet(df: pd.DataFrame, path: str | Path) -> None:
    """Write ``df`` as Parquet (needs pyarrow); nested cells as JSON text; the store's naive times as UTC (as the
    text formats say with ``+00:00``), so exports in different formats join on the same instants."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise UsageError("Parquet export needs pyarrow: pip install 'rltool[parquet]'") from None
    flat = flatten(df)
    for col in flat.columns:
        if pd.api.types.is_datetime64_dtype(flat[col]) and getattr(flat[col].dt, "tz", None) is None:
            flat[col] = flat[col].dt.tz_localize("UTC")
    flat.to_parquet(path, index=False)


def render(df: pd.DataFrame, fmt: str) -> str:
    """``df`` as text in a text format (csv, md, latex, json)."""
    fmt = check_format(fmt)
    if fmt == "parquet":
        raise UsageError("Parquet is binary: give an output file with -o FILE.parquet")
    return {"csv": to_csv, "md": to_markdown, "latex": to_latex, "json": to_json}[fmt](df)


def replace_atomically(target: Path, make: Callable[[Path], None]) -> None:
    """``make(tmp)`` writes a file beside ``target`` (same suffix), which then replaces ``target`` in one step: a
    Ctrl-C or an error while writing leaves whatever ``target`` held before, never an empty or cut file. A symlink's
    file is replaced (the link kept), with its mode; what is no regular file (a device such as /dev/stdout, a FIFO,
    a shell's ``>(...)``), or a file in a folder this process may not write, is written in place, as given."""
    if target.is_dir():
        raise UsageError(f"cannot write {target}: it is a folder; give a file name")
    if target.exists() and not target.is_file():
        make(target)
        return
    real = Path(os.path.realpath(target)) if target.is_symlink() else target
    if real.exists() and not os.access(real, os.W_OK):  # a read-only file is not replaced behind its back
        raise OSError(errno.EACCES, os.strerror(errno.EACCES), str(target))
    if real.exists() and not os.access(real.parent, os.W_OK):
        make(real)  # no file can be made beside it: in place, as open(target, "w") would
        return
    tmp = real.with_name(f".{real.stem}.{os.getpid()}.tmp{real.suffix}")
    try:
        make(tmp)
        if real.exists():
            shutil.copymode(real, tmp)
        os.replace(tmp, real)
    except OSError as exc:  # name the file the user gave, not the temporary one
        raise OSError(exc.errno, exc.strerror, str(target)) from None
    finally:
        tmp.unlink(missing_ok=True)


def write(df: pd.DataFrame, fmt: str, path: str | Path | None) -> str | None:
    """Write ``df`` to ``path`` in ``fmt`` (replacing the file only once it is whole); without a path return the
    text (for stdout)."""
    fmt = check_format(fmt)
    if path is None:
        return render(df, fmt)
    target = Path(path)
    if not target.parent.exists():
        raise UsageError(f"cannot write {target}: folder {target.parent} does not exist")
    if fmt == "parquet":
        replace_atomically(target, lambda tmp: write_parquet(df, tmp))
    else:
        text = render(df, fmt)
        replace_atomically(target, lambda tmp: tmp.write_text(text, encoding="utf-8", newline=""))
    return None
