"""Small helpers every bench script shares: machine description, progressive JSON, timing, tables."""

from __future__ import annotations

import datetime
import json
import os
import platform
import statistics
import subprocess
import time
from collections.abc import Callable, Sequence
from typing import Any


def cpu_name() -> str:
    """lscpu's model name (falls back to platform.processor())."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, Any]:
    """Where the numbers come from: accelerator (or CPU) name, core count, jax version, date."""
    import jax

    d = jax.devices()[0]
    return {
        "device": f"{d.platform}:{getattr(d, 'device_kind', '')}",
        "device_count": jax.device_count(),
        "backend": jax.default_backend(),
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "date": datetime.date.today().isoformat(),
    }


class Report:
    """A JSON result file written after every row (a run killed mid-way keeps what it measured)."""

    def __init__(self, bench: str, path: str | None, config: dict[str, Any]):
        self.path = path
        self.data: dict[str, Any] = {"bench": bench, "machine": machine(), "config": config, "rows": [],
                                     "complete": False}

    def add(self, row: dict[str, Any]) -> None:
        self.data["rows"].append(row)
        print("  " + json.dumps(row, default=_jsonable), flush=True)
        self.flush()

    def set(self, key: str, value: Any) -> None:
        self.data[key] = value
        self.flush()

    def flush(self) -> None:
        if not self.path:
            return
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        tmp = f"{self.path}.tmp"
        with open(tmp, "w") as f:
            json.dump(self.data, f, indent=1, default=_jsonable)
        os.replace(tmp, self.path)

    def finish(self) -> dict[str, Any]:
        self.data["complete"] = True
        self.flush()
        return self.data


def _jsonable(x: Any) -> Any:
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)


def timed_runs(fn: Callable[[], Any], runs: int) -> list[float]:
    """Wall seconds of ``runs`` calls of ``fn`` (which must block until its result is ready)."""
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs))


def fmt(x: Any) -> str:
    if isinstance(x, float):
        if x != x:
            return "n/a"
        if abs(x) >= 1e4 or (0 < abs(x) < 1e-2):
            return f"{x:.3g}"
        return f"{x:.3g}" if abs(x) < 10 else f"{x:,.1f}"
    return str(x)


def print_table(rows: Sequence[dict[str, Any]], cols: Sequence[tuple[str, str]]) -> str:
    """Markdown table of ``rows`` with (key, header) columns; printed and returned."""
    lines = ["| " + " | ".join(h for _, h in cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(k, "")) for k, _ in cols) + " |")
    text = "\n".join(lines)
    print(text, flush=True)
    return text


def csv_ints(text: str) -> list[int]:
    return [int(float(s)) for s in str(text).split(",") if s.strip()]


def csv_strs(text: str) -> list[str]:
    return [s.strip() for s in str(text).split(",") if s.strip()]


def random_policy_args(doc: str, policies: dict, episodes: int, horizons: list[int], argv: list[str] | None):
    """The shared CLI of the random-policy exploration diagnostics (``nav_explore``, ``doorkey_explore``):
    ``--episodes``, ``--horizons``, ``--policies`` (checked against ``policies``), ``--json``. Returns the
    parsed arguments and the chosen policy names; bad input exits with argparse's usage error."""
    import argparse

    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=episodes)
    ap.add_argument("--horizons", type=int, nargs="+", default=horizons)
    ap.add_argument("--policies", default=",".join(policies), help=f"comma list of {sorted(policies)}")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    names = [n for n in args.policies.split(",") if n]
    bad = [n for n in names if n not in policies]
    if bad or args.episodes < 1 or min(args.horizons) < 1:
        ap.error(f"--policies must be from {sorted(policies)}; --episodes and --horizons must be positive")
    return args, names


def dump_rows(path: str | None, bench: str, rows: list[dict], **extra: Any) -> None:
    """Write ``{"bench", "device", **extra, "rows"}`` to ``path`` (nothing if None): the diagnostics' JSON."""
    if not path:
        return
    import jax

    with open(path, "w") as f:
        json.dump({"bench": bench, "device": jax.devices()[0].device_kind, **extra, "rows": rows}, f, indent=1)
