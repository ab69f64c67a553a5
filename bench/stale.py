"""Which published results no longer match today's defaults: ``python -m bench.run stale``.

A published number comes from the code and defaults of its day. Every raw file in ``bench/results/`` that
records a configuration is checked against the configuration today's code builds for the same command:

* an ``lsts table`` results.json (``*_table.json``): each row's stored config against
  :func:`lsts_jax.experiment.table_configs` for the table's stored plan (preset, sizes, overrides);
* a file of ``runs``, each an ``lsts train`` command with its summary.json as ``output``: the summary's
  config against the config that command builds today (an ``lsts table`` command's results.json as
  ``output``: row by row, as above);
* both: the env's constructor options (``env_config``, the physics step of the Panda envs ...) against
  today's defaults for the stored ``env_options`` (``env.<option>`` in the differing fields).

A row whose stored config differs is stale: its numbers must be rerun or marked stale in bench/RESULTS.md
(``tests/test_published_results.py`` checks the marking). Runs of other commands record no config here and
are listed as ``unchecked``.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shlex
import sys
from collections.abc import Mapping
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench._common import print_table  # noqa: E402
from envs_jax.registry import constructor_options  # noqa: E402
from lsts_jax import experiment  # noqa: E402
from lsts_jax.config import load_config, parse_set_args  # noqa: E402

RESULTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")

#: For files written before runs recorded ``env_config``: the constructor defaults that have changed since,
#: at their value then (an option the run did not set had it).
ENV_DEFAULTS_BEFORE_RECORDING: dict[str, dict[str, Any]] = {
    env: {"n_substeps": 5} for env in ("panda_reach", "panda_push", "panda_push2")  # 8 ms until 2026-12-24
}


def env_staleness(env: str | None, env_options: Mapping[str, Any] | None,
                  env_config: Mapping[str, Any] | None) -> list[str]:
    """``env.<option>`` for each env constructor option whose stored value differs from what the stored
    ``env_options`` build today (nothing for an env outside the registry)."""
    today = constructor_options(env, env_options) if env else None
    if today is None:
        return []
    if env_config is None:
        env_config = {**today, **ENV_DEFAULTS_BEFORE_RECORDING.get(env, {}), **dict(env_options or {})}
    return [f"env.{k}" for k in sorted(today) if k in env_config and env_config[k] != today[k]]


def table_plan(data: Mapping[str, Any]) -> tuple[str, str, dict[str, Any]]:
    """(preset, sizes, overrides) of a stored table, also for the older settings format (budget, DiRL's K
    and the env batches as their own keys): those become the same overrides today's sizes would need."""
    s = dict(data.get("settings") or {})
    raw = s.get("overrides") or []
    overrides = dict(raw) if isinstance(raw, Mapping) else dict(tuple(kv) for kv in raw)
    sizes = s.get("sizes") or ("paper" if s.get("budget") == experiment.TABLE_SIZES["paper"]["budget"] else "quick")
    base = experiment.TABLE_SIZES[sizes]
    if s.get("budget") not in (None, base["budget"]):
        overrides.setdefault("budget", s["budget"])
    if s.get("dirl_edge_interactions") not in (None, base["edge_interactions"]):
        overrides.setdefault("edge_interactions", s["dirl_edge_interactions"])
    for key, algos in (("full_task_envs", ("scratch", "gsrs", "tscl")), ("dirl_envs", ("dirl", "dirl_c"))):
        if s.get(key) is not None:
            for a in algos:
                overrides.setdefault(f"{a}.ppo.num_envs", s[key])
    if s.get("full_task_envs") is not None:
        overrides.setdefault("qrm.num_envs", s["full_task_envs"])
    if s.get("eval_budget"):
        overrides.setdefault("train_until", s["eval_budget"])
    return s.get("preset", "quick"), sizes, overrides


def table_staleness(data: Mapping[str, Any]) -> dict[str, list[str]]:
    """Per row of a stored ``lsts table`` results.json: the dotted config fields that differ today."""
    preset, sizes, overrides = table_plan(data)
    rows = data["results"]
    configs = experiment.table_configs(list(rows), data["env"], preset, sizes, overrides)
    env = env_staleness(data["env"], data.get("env_options"), data.get("env_config"))
    return {a: experiment.stale_fields(row, configs[a]) + env for a, row in rows.items()}


def train_staleness(command: str, summary: Mapping[str, Any]) -> list[str] | None:
    """The fields in which ``summary``'s config differs from what ``command`` (an ``lsts train`` line) builds
    today; None for another command."""
    from lsts_jax import cli

    words = shlex.split(command)
    if words[:2] != ["lsts", "train"]:
        return None
    args = cli.build_parser().parse_args(words[1:])
    config = load_config(args.algo, args.env, args.preset, parse_set_args(args.set))
    return experiment.stale_fields(summary, config) + env_staleness(summary.get("env", args.env),
                                                                    summary.get("env_options"),
                                                                    summary.get("env_config"))


def _is_table(data: Any) -> bool:
    """Whether ``data`` is an ``lsts table`` results.json (its rows under ``results``, its plan in ``settings``)."""
    return isinstance(data, Mapping) and isinstance(data.get("results"), Mapping) and "settings" in data


def _table_rows(name: str, table: Mapping[str, Any], prefix: str = "") -> list[dict[str, Any]]:
    """``check_file``'s rows for a table's results.json, one per algorithm (named ``prefix`` + algo)."""
    return [{"file": name, "row": prefix + algo, "status": "stale" if fields else "current", "fields": fields}
            for algo, fields in table_staleness(table).items()]


def check_file(path: str) -> list[dict[str, Any]]:
    """One row per table row or run of ``path``: ``file``, ``row``, ``status`` (current / stale / unchecked)
    and ``fields`` (the differing ones)."""
    with open(path) as f:
        data = json.load(f)
    name = os.path.basename(path)
    out = []
    if _is_table(data):
        return _table_rows(name, data)
    for i, run in enumerate(data.get("runs", []) if isinstance(data, Mapping) else []):
        summary = run.get("output") if isinstance(run, Mapping) else None
        if _is_table(summary):  # an lsts table command: its results.json, row by row
            out += _table_rows(name, summary, f"run {i}: ")
            continue
        fields = None
        if isinstance(summary, Mapping) and "config" in summary and run.get("command"):
            fields = train_staleness(run["command"], summary)
        status = "unchecked" if fields is None else ("stale" if fields else "current")
        out.append({"file": name, "row": f"run {i}", "status": status, "fields": fields or []})
    return out


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default=RESULTS_DIR, help="folder of raw result files (default: bench/results)")
    p.add_argument("--json", default=None, help="also write the rows here")
    a = p.parse_args(argv)
    rows = [r for path in sorted(glob.glob(os.path.join(a.results, "*.json"))) for r in check_file(path)]
    shown = [{**r, "fields": ", ".join(r["fields"][:4]) + (" ..." if len(r["fields"]) > 4 else "")} for r in rows]
    print_table(shown, [("file", "file"), ("row", "row"), ("status", "status"), ("fields", "differs in")])
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
