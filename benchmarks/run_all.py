"""Every benchmark in one command, and the README's performance section regenerated from it.

Runs, each in its own process (each sets the BLAS threads before numpy is imported):

* ``bench_step.py``: the whole step at N = 15 for every backend × form × kind, the cvxpy
  formulations of the same QP, the step against N;
* ``bench_scale.py``: the Riccati path against per-axis DAQP for N up to 120, bigger
  generic systems (16 / 48 / 128 QP variables), the step item by item against the bare
  solver work, and the peers on the same QPs (bare DAQP on the dense condensed QP, a
  hand-written sparse OSQP, cvxpy);
* ``bench_startup.py``: the first call (import to a ready controller, warm and cold cache);
* ``bench_sets.py``: Ω at α* and the whole ``lbmpc sets``;
* ``bench_campaign.py``: the campaign's per-core throughput and its scaling on Dask.

It writes ``NAME.json`` and ``NAME.md`` (the script's own report) for each into ``--out``
and ``benchmarks.md`` (all of them, with the machine, the commit and the command). With
``--write-readme`` it also replaces the README's block between ``<!-- benchmarks:begin -->``
and ``<!-- benchmarks:end -->`` by the summary tables (and ``docs/benchmarks-latest.md`` by
``benchmarks.md``), only if every part succeeded; the exit status is 1 if one failed.

Usage::

    .venv/bin/python benchmarks/run_all.py --out results/bench              # ~15 min
    .venv/bin/python benchmarks/run_all.py --quick --out results/bench-quick  # ~5 min
    .venv/bin/python benchmarks/run_all.py --out results/bench --write-readme
    .venv/bin/python benchmarks/run_all.py --from-results results/bench --write-readme

A benchmark, not a test: it asserts nothing, and its numbers depend on the machine and on
its load (every part reports the load average before and after).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BEGIN = "<!-- benchmarks:begin -->"
END = "<!-- benchmarks:end -->"

#: (name, script, full arguments, quick arguments, prints markdown)
PARTS: tuple[tuple[str, str, tuple[str, ...], tuple[str, ...], bool], ...] = (
    ("step", "bench_step.py", ("--markdown",), ("--quick", "--markdown"), True),
    ("scale", "bench_scale.py", ("--markdown",), ("--quick", "--markdown"), True),
    ("startup", "bench_startup.py", ("--markdown",), ("--markdown", "--repeats", "2"), True),
    ("sets", "bench_sets.py", ("--no-old",), ("--no-old", "--repeat", "1"), False),
    ("campaign", "bench_campaign.py", ("--markdown",), ("--quick", "--markdown"), True),
)

#: Issue targets the summary checks (numbers from the parts' JSON).
TARGET_N60_US = 300.0
TARGET_N120_US = 600.0
TARGET_128_US = 300.0
TARGET_STEP_OVER_BARE = 1.5
TARGET_FIRST_CALL_S = 2.0
TARGET_OMEGA_S = 10.0
TARGET_SETS_S = 30.0
TARGET_CORE_RATE = 150.0


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/benchmarks", metavar="DIR",
                   help="folder for the parts' JSON and reports (default %(default)s)")
    p.add_argument("--quick", action="store_true", help="every part's quick variant")
    p.add_argument("--only", default=None,
                   help="comma-separated parts to run (default all: step,scale,startup,sets,"
                        "campaign)")
    p.add_argument("--from-results", metavar="DIR", default=None,
                   help="do not run: render the summary from a folder of an earlier run")
    p.add_argument("--write-readme", action="store_true",
                   help="regenerate the README's performance block and docs/benchmarks-latest.md")
    p.add_argument("--readme", default=str(ROOT / "README.md"), help="the README to rewrite")
    return p.parse_args(argv)


# ----------------------------------------------------------------------------- running
def _atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (no half file)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def run_part(name: str, script: str, args: Sequence[str], out: Path) -> dict[str, Any]:
    """One benchmark in its own process: its report (stdout) and JSON into ``out``."""
    json_path = out / f"{name}.json"
    cmd = [sys.executable, str(HERE / script), *args, "--json", str(json_path)]
    print(f"[{name}] {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    _atomic_write(out / f"{name}.md", proc.stdout)
    ok = proc.returncode == 0 and json_path.exists()
    print(f"[{name}] {'done' if ok else f'FAILED (exit {proc.returncode})'} in {wall:.0f} s",
          file=sys.stderr, flush=True)
    return {"name": name, "command": " ".join(["python", f"benchmarks/{script}", *args]),
            "returncode": proc.returncode, "ok": ok, "wall_s": round(wall, 1)}


def _git_commit() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, cwd=ROOT, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, cwd=ROOT).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# ----------------------------------------------------------------------------- summary
def _load(folder: Path, name: str) -> dict[str, Any] | None:
    path = folder / f"{name}.json"
    if not path.exists():
        return None
    with path.open(encoding="utf-8") as fh:
        data: dict[str, Any] = json.load(fh)
    return data


def _us(x: Any) -> str:
    if not isinstance(x, (int, float)) or x != x:
        return "—"
    return f"{x:,.0f}"


def _verdict(ok: bool | None) -> str:
    return "—" if ok is None else ("met" if ok else "**not met**")


def _table(head: list[str], rows: list[list[str]], n_left: int = 1) -> list[str]:
    out = ["| " + " | ".join(head) + " |",
           "|" + "|".join("---" if i < n_left else "---:" for i in range(len(head))) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def _scale_rows(scale: dict[str, Any]) -> tuple[list[list[str]], dict[tuple[str, int], float]]:
    rows, riccati = [], {}
    for run in scale.get("A", {}).get("runs", []):
        p = run["paths"]
        r, g = p.get("riccati", {}), p.get("per_group", {})
        riccati[(run["kind"], run["N"])] = r.get("step", {}).get("median", float("nan"))
        rows.append([run["kind"], str(run["N"]), str(run["n_var"]),
                     _us(r.get("step", {}).get("median")), _us(r.get("step", {}).get("p99")),
                     _us(g.get("step", {}).get("median")), _us(g.get("step", {}).get("p99")),
                     f"{run.get('ratio_median', {}).get('per_group', float('nan')):.2f}×",
                     f"{run.get('max_abs_du', {}).get('per_group', float('nan')):.1e}"])
    return rows, riccati


def summary(folder: Path, parts: list[dict[str, Any]] | None = None) -> str:
    """The README's performance block from the parts' JSON in ``folder``."""
    step, scale = _load(folder, "step"), _load(folder, "scale")
    startup, sets_, campaign = _load(folder, "startup"), _load(folder, "sets"), _load(
        folder, "campaign")
    machine = (scale or step or {}).get("machine", {})
    lines = [BEGIN, "",
             "*Generated by `benchmarks/run_all.py` from its measurements (do not edit by "
             "hand; with `--write-readme` every part's full report is in "
             "[docs/benchmarks-latest.md](docs/benchmarks-latest.md), and in `benchmarks.md` "
             "of the output folder).*", ""]
    if machine:
        vers = ", ".join(f"{k} {v}" for k, v in machine.get("versions", {}).items())
        lines += [f"Measured {machine.get('date', '?')} on {machine.get('cpu', '?')} "
                  f"(`nproc` = {machine.get('nproc', '?')}), one BLAS thread, load average "
                  f"{machine.get('loadavg_start', '?')} → {machine.get('loadavg_end', '?')} "
                  f"during the scaling part; {vers}.", ""]
    targets: list[list[str]] = []
    if step:
        lines += ["**The whole step at N = 15** (`bench_step.py`; closed loop, paper's step "
                  "manoeuvre; µs):", ""]
        rows = []
        for r in step.get("runs", []):
            fb = sum(v for k, v in r.get("statuses", {}).items() if k != "optimal")
            solver = "riccati" if r.get("path") == "riccati" else r["solver"]
            rows.append([r["kind"], solver, r["qp_form"], r.get("path", "?"),
                         _us(r["step"]["median"]), _us(r["step"]["p99"]), str(fb)])
        lines += _table(["kind", "solver", "form", "path", "median", "p99", "fallbacks"], rows, 4)
        for c in step.get("cvxpy", []):
            lines.append("")
            lines.append(f"cvxpy + {c['solver']} on the same QPs: {_us(c['solve']['median'])} µs "
                         f"median per `problem.solve()`; largest difference {c['max_abs_dmu']:.1e}.")
        lines.append("")
    if scale:
        rows, riccati = _scale_rows(scale)
        if rows:
            lines += ["**Against the horizon** (`bench_scale.py` A; the Riccati path and "
                      "per-axis DAQP flown interleaved on the same measurements; µs):", ""]
            lines += _table(["kind", "N", "QP variables", "riccati median", "riccati p99",
                             "per_group median", "per_group p99", "per_group / riccati",
                             "max abs Δu"], rows, 1)
            lines.append("")
            n60, n120 = riccati.get(("lbmpc", 60)), riccati.get(("lbmpc", 120))
            n15 = next((run for run in scale["A"]["runs"]
                        if run["kind"] == "lbmpc" and run["N"] == 15), None)
            if n60 is not None:
                targets.append(["LBMPC step at N = 60 ≤ 300 µs", f"{_us(n60)} µs",
                                _verdict(n60 <= TARGET_N60_US)])
            if n120 is not None:
                targets.append(["LBMPC step at N = 120 ≤ 600 µs", f"{_us(n120)} µs",
                                _verdict(n120 <= TARGET_N120_US)])
            if n15 is not None:
                ratio = n15.get("ratio_median", {}).get("per_group", float("nan"))
                targets.append(["N = 15 not slower than today's path",
                                f"per_group / riccati {ratio:.2f}×", _verdict(ratio >= 1.0)])
        brows = []
        big = None
        for run in scale.get("B", {}).get("runs", []):
            cells = []
            for path in ("riccati", "per_group", "full"):
                st = run["paths"].get(path, {}).get("step", {}).get("median")
                cells.append(_us(st) if st is not None else "—")
            brows.append([run["kind"], str(run["n_var"]), *cells])
            if run["kind"] == "lbmpc" and run["n_var"] >= 128:
                big = run["paths"].get("riccati", {}).get("step", {}).get("median")
        if brows:
            lines += ["**Bigger systems** (`bench_scale.py` B: a chain of springs and carts, one "
                      "group, N = 15; median µs; per_group takes at most 64 variables):", ""]
            lines += _table(["kind", "QP variables", "riccati", "per_group", "full"], brows, 1)
            lines.append("")
            for note in scale["B"].get("crossover", []):
                lines.append(f"* {note}")
            lines.append("")
        if big is not None:
            targets.append(["128-variable system ≤ 300 µs (LBMPC)", f"{_us(big)} µs",
                            _verdict(big <= TARGET_128_US)])
        c = scale.get("C", {}).get("riccati")
        if c:
            ds = c.get("default_step") or {}
            if ds:
                ratio = ds["ratio_over_bare_median"]
                lines += [f"**The default step against its bare solver** (`bench_scale.py` C; "
                          f"lbmpc, N = 15, Riccati path, its step one compiled call; each "
                          f"replayed the same measurements, taking turns with its twin by "
                          f"blocks of {ds['block']} steps): step "
                          f"{ds['step']['median']:.1f} µs (median; the compiled call "
                          f"{ds['call']['median']:.1f} µs, of which "
                          f"{ds.get('other_compiled_median_us', float('nan')):.1f} µs beyond "
                          f"the solver: the dual EKF, the learned block and target, the box "
                          f"and row checks, the command; the Python around it "
                          f"{ds['python_around_median_us']:.1f} µs: argument checks, the "
                          f"info's arrays), bare solver "
                          f"{ds['bare']['median']:.1f} µs (`_rk.solve_groups` on the same "
                          f"QPs, from the Python step): **{ratio:.2f}×** (ratio of the "
                          f"medians; over the blocks, quartiles "
                          f"{ds['ratio_blocks_quartiles']}); "
                          f"the same step as Python between its kernels "
                          f"{ds['python_step']['median']:.0f} µs.", ""]
            else:
                ratio = c.get("ratio_plain_step_over_bare_median", float("nan"))
            items = c.get("items", {})
            irows = [[k + (" (inside the items above)" if k.startswith("bare")
                           or k == "compiled kernels" else ""),
                      f"{v['median']:.1f}", f"{100 * v.get('share', 0.0):.0f} %"]
                     for k, v in items.items()]
            lines += ["**The step as Python between its kernels, item by item** "
                      "(`bench_scale.py` C; the general step of every other configuration "
                      "and of the unusual steps; medians, µs; *bare solver* = the compiled "
                      "solver call):", ""]
            lines += _table(["item", "median µs", "share of the step"], irows, 1)
            lines += ["", f"That step {c['step_plain']['median']:.0f} µs, bare solver "
                      f"{c['bare']['median']:.0f} µs: "
                      f"{c['ratio_plain_step_over_bare_median']:.2f}×."]
            comp = c.get("compiled")
            if comp:
                lines += [f"Its compiled work {comp['median_us']:.0f} µs (the solver and "
                          f"{comp['kernel_calls_per_step']:.0f} other kernel calls, "
                          f"{comp['kernels_median_us']:.0f} µs; Python between them "
                          f"{comp['glue_median_us']:.0f} µs): "
                          f"{comp['floor_ratio']:.2f}× the bare solver with no Python between "
                          "the kernels."]
            lines.append("")
            targets.append(["default step ≤ 1.5 × the bare solver work", f"{ratio:.2f}×",
                            _verdict(ratio <= TARGET_STEP_OVER_BARE)])
        drows = []
        for run in scale.get("D", {}).get("runs", []):
            drows.append([str(run["N"]), "ours: whole step / bare solver",
                          f"{_us(run['ours']['step_median'])} / {_us(run['ours']['bare_median'])}",
                          "1", "—"])
            for peer in run.get("peers", []):
                drows.append([str(run["N"]), peer["name"], _us(peer["solve"]["median"]),
                              f"{peer.get('ratio_to_step', float('nan')):.1f}×",
                              f"{peer.get('max_abs_diff', float('nan')):.1e}"])
        if drows:
            lines += ["**Peers on the same QPs** (`bench_scale.py` D; median µs per QP):", ""]
            lines += _table(["N", "formulation", "median µs", "vs our step", "largest difference"],
                            drows, 2)
            lines.append("")
    if startup:
        lines += ["**First call** (`bench_startup.py`: fresh processes):", ""]
        lines += _startup_lines(startup, targets)
        lines.append("")
    if sets_:
        lines += _sets_lines(sets_, targets)
    if campaign:
        lines += _campaign_lines(campaign, targets)
    if targets:
        lines += ["**Targets** (the project's performance targets, checked from the numbers "
                  "above):", ""]
        lines += _table(["target", "measured", ""], targets, 1)
        lines.append("")
    if parts:
        lines.append("Parts: " + "; ".join(f"`{p['command']}` {p['wall_s']:.0f} s"
                                           for p in parts) + ".")
        lines.append("")
    lines.append(END)
    return "\n".join(lines)


def _startup_lines(startup: dict[str, Any], targets: list[list[str]]) -> list[str]:
    cases = startup.get("cases", {})
    rows, ready = [], None
    for key, case in cases.items():
        if not isinstance(case, dict):
            continue
        cells = [key]
        for field, scale, fmt in (("import_lbmpc", 1.0, "{:.2f}"), ("ready", 1.0, "{:.2f}"),
                                  ("first_step", 1e3, "{:.1f}"), ("compile_s", 1.0, "{:.0f}")):
            v = case.get(field)
            cells.append(fmt.format(v * scale) if isinstance(v, (int, float)) else "—")
        rows.append(cells)
        if key.startswith("lbmpc") and key.endswith("warm"):
            ready = case.get("ready")
    out = _table(["case", "import lbmpc s", "ready s", "first step ms", "compiling s"], rows, 1)
    if isinstance(ready, (int, float)):
        targets.append(["ready for the first step ≤ 2 s from the start of the process "
                        "(warm cache)", f"{ready:.2f} s", _verdict(ready <= TARGET_FIRST_CALL_S)])
    return out


def _sets_lines(sets_: dict[str, Any], targets: list[list[str]]) -> list[str]:
    import statistics

    def med(key: str) -> float | None:
        xs = sets_.get(key)
        return float(statistics.median(xs)) if isinstance(xs, list) and xs else None

    omega, bis, cli = med("omega_new_s"), med("bisection_new_s"), med("cli_new_s")
    parts = []
    if omega is not None:
        parts.append(f"Ω at α* in {omega:.1f} s")
        targets.append(["Ω at α* ≤ 10 s", f"{omega:.1f} s", _verdict(omega <= TARGET_OMEGA_S)])
    if bis is not None:
        parts.append(f"the bisection for α* in {bis:.1f} s")
    if cli is not None:
        parts.append(f"the whole `lbmpc sets` in {cli:.1f} s")
        targets.append(["`lbmpc sets` ≤ 30 s", f"{cli:.1f} s", _verdict(cli <= TARGET_SETS_S)])
    if not parts:
        return ["**Invariant sets** (`bench_sets.py`): see the report.", ""]
    return [f"**Invariant sets** (`bench_sets.py`, medians): {', '.join(parts)}.", ""]


def _campaign_lines(campaign: dict[str, Any], targets: list[list[str]]) -> list[str]:
    tp = campaign.get("throughput", {})
    rows = []
    for c in tp.get("configs", []):
        rows.append([c["preset"], c["kind"], f"{c['rate_median']:.0f}",
                     f"{c['cpu_rate_median']:.0f}", _us(c.get("period_us_median")),
                     _us(c.get("step_us_median"))])
    for preset, p in tp.get("paired", {}).items():
        rows.append([preset, "paired (both + draw)", f"{p['rate_median']:.0f}",
                     f"{p['cpu_rate_median']:.0f}", "—", "—"])
    if not rows:
        return ["**Campaign throughput**: see the report.", ""]
    default = next((c["rate_median"] for c in tp.get("configs", [])
                    if c["preset"] == "default" and c["kind"] == "lbmpc"), None)
    if default is not None:
        targets.append(["campaign: default LBMPC, simulated s per wall s on one core ≥ 150",
                        f"{default:.0f}", _verdict(default >= TARGET_CORE_RATE)])
    out = ["**Campaign throughput** (`bench_campaign.py`, one core, in-process):", ""]
    out += _table(["preset", "controller", "simulated s / wall s", "simulated s / CPU s",
                   "period µs", "step µs (median)"], rows, 2)
    return [*out, ""]


def replace_block(readme: str, block: str) -> str:
    """``readme`` with the text between the markers (inclusive) replaced by ``block``."""
    i, j = readme.find(BEGIN), readme.find(END)
    if i < 0 or j < i:
        raise ValueError(f"the README has no {BEGIN} … {END} block")
    return readme[:i] + block + readme[j + len(END):]


def full_report(folder: Path, parts: list[dict[str, Any]], commit: str, command: str) -> str:
    """Every part's own report, with the machine, the commit and the command."""
    out = [f"# Benchmarks ({_dt.datetime.now().astimezone().isoformat(timespec='seconds')})", "",
           f"Commit {commit}; command `{command}`.", ""]
    for p in parts:
        out += [f"## {p['name']} (`{p['command']}`, {p['wall_s']:.0f} s"
                f"{'' if p['ok'] else ', FAILED'})", ""]
        md = folder / f"{p['name']}.md"
        text = md.read_text(encoding="utf-8") if md.exists() else "(no output)"
        markdown = next(x[4] for x in PARTS if x[0] == p["name"])
        out += [text.strip() if markdown else f"```\n{text.strip()}\n```", ""]
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    command = "python benchmarks/run_all.py " + " ".join(argv if argv is not None else sys.argv[1:])
    names = [p[0] for p in PARTS]
    if args.from_results:
        folder = Path(args.from_results)
        meta_path = folder / "run_all.json"
        if not meta_path.is_file():
            print(f"run_all.py: error: --from-results: {folder} holds no run_all.json (not "
                  "the --out folder of a run_all.py run)", file=sys.stderr)
            return 2
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        parts = meta.get("parts", [])
    else:
        only = None if args.only is None else {s.strip() for s in args.only.split(",")}
        unknown = sorted((only or set()) - set(names))
        if only is not None and (unknown or not only):
            what = f"unknown part(s) {', '.join(map(repr, unknown))}" if unknown else "no part"
            print(f"run_all.py: error: --only: {what}; the parts are {', '.join(names)}",
                  file=sys.stderr)
            return 2
        folder = Path(args.out)
        folder.mkdir(parents=True, exist_ok=True)
        parts = []
        for name, script, full, quick, _md in PARTS:
            if only is not None and name not in only:
                continue
            parts.append(run_part(name, script, quick if args.quick else full, folder))
        meta = {"parts": parts, "commit": _git_commit(), "command": command}
        _atomic_write(folder / "run_all.json", json.dumps(meta, indent=2))
    commit = str(meta.get("commit", _git_commit()))
    report = full_report(folder, parts, commit, str(meta.get("command", command)))
    _atomic_write(folder / "benchmarks.md", report)
    block = summary(folder, parts)
    _atomic_write(folder / "summary.md", block)
    print(block)
    failed = [p["name"] for p in parts if not p["ok"]]
    if failed:
        print(f"run_all.py: part(s) failed: {', '.join(failed)}; the README was not touched",
              file=sys.stderr)
        return 1
    if args.write_readme:
        missing = sorted(set(names) - {p["name"] for p in parts})
        if missing:
            print(f"run_all.py: --write-readme needs every part; this run lacks "
                  f"{', '.join(missing)}: the README was not touched", file=sys.stderr)
            return 1
        readme = Path(args.readme)
        _atomic_write(readme, replace_block(readme.read_text(encoding="utf-8"), block))
        _atomic_write(readme.resolve().parent / "docs" / "benchmarks-latest.md", report)
        print(f"rewrote the performance block of {readme} and docs/benchmarks-latest.md",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
