"""The mutation run over the core math (issue 53, item 4): how many small changes to
``model/losses.py``, ``model/sampling.py``, ``model/graph.py``, ``model/attention.py`` and
``evaluation/metrics.py`` the fast ``core`` unit tests notice.

    pip install -e ".[test,mutation]"
    python scripts/mutation.py               # run mutmut (resumable), then write the summary
    python scripts/mutation.py --summary     # only the summary of what mutants/ holds

mutmut's settings are pyproject.toml's ``[tool.mutmut]``: the five modules, the test files that
hold ``core`` tests (``-m core``: no golden, parity or committed-results test, nothing that
trains), string mutations off (the text of messages is no math), each mutant's tests in a
process forked from a server that has imported jax. The compiled programs of the unchanged
code are shared across the mutants' test sessions through one compile cache
(``KAGT_TEST_COMPILE_CACHE``, under ``runs/mutation/``). Not part of CI: on the 2-core dev box
the run takes over an hour (docs/testing.md).

The survivors are explained in ``docs/mutation_equivalent.toml`` (mutant name -> why it cannot
change a result: an equivalent mutant); the summary (``results/mutation/summary.json`` and
``docs/mutation.md``) lists every survivor with its diff and its reason, and the score
``(killed + timeout) / (mutants - equivalent)`` per module and in all.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tomllib
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MUTANTS = ROOT / "mutants"
EQUIVALENT = ROOT / "docs" / "mutation_equivalent.toml"
SUMMARY = ROOT / "results" / "mutation" / "summary.json"
DOC = ROOT / "docs" / "mutation.md"
GOAL = 0.85  # issue 53: at least 85% of the non-equivalent mutants killed
STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no tests", 33: "no tests", 34: "skipped",
          36: "timeout", 24: "timeout", -24: "timeout", 152: "timeout", 255: "timeout",
          None: "not checked"}
ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def mutmut() -> str:
    """mutmut beside this interpreter (a venv that is not activated), else the one on PATH."""
    own = Path(sys.executable).parent / "mutmut"
    return str(own) if own.is_file() else (shutil.which("mutmut") or "mutmut")


def run(children: int, only=()) -> int:
    """``mutmut run`` (``only``: mutant-name patterns, e.g. ``kagt_jax.model.graph*``)."""
    env = {**os.environ, "KAGT_TEST_COMPILE_CACHE": str(ROOT / "runs" / "mutation" / "xla"),
           "XLA_FLAGS": ONE_THREAD}
    return subprocess.call([mutmut(), "run", "--max-children", str(children), *only], cwd=ROOT,
                           env=env)


def statuses() -> dict[str, str]:
    """``{mutant name: status}`` from mutmut's ``.meta`` files under ``mutants/``."""
    out = {}
    for meta in sorted(MUTANTS.rglob("*.py.meta")):
        for name, code in json.loads(meta.read_text())["exit_code_by_key"].items():
            out[name] = STATUS.get(code, "suspicious")
    return out


def diff(name: str) -> str:
    """The mutant's change as ``-``/``+`` lines (``mutmut show``)."""
    text = subprocess.run([mutmut(), "show", name], cwd=ROOT, capture_output=True,
                          text=True).stdout
    return "\n".join(ln for ln in text.splitlines()
                     if ln[:1] in "-+" and not ln.startswith(("---", "+++")))


def module_of(name: str) -> str:
    return name.rsplit(".x_", 1)[0]


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()


def source_of(mod: str) -> str:
    """The git blob id of a mutated module's file as it is now (``git hash-object``)."""
    return git("hash-object", mod.replace(".", "/") + ".py")


def carried(previous: dict, st: dict) -> tuple[dict, list]:
    """The modules of ``previous`` (the committed summary) that this run did not check and
    whose source is unchanged since ``previous`` checked them: ``({module: entry}, survivors)``.

    A module counts as unchanged when its file's blob id now equals the one recorded with the
    entry (``source``; for a summary written before ids were recorded, the blob at the summary's
    commit). Each carried entry keeps ``run_at``, the commit its mutants were checked at.
    """
    out, survivors = {}, []
    for mod, entry in previous.get("modules", {}).items():
        mine = [s for n, s in st.items() if module_of(n) == mod]
        if mine and any(s != "not checked" for s in mine):
            continue  # checked by this run
        run_at = entry.get("run_at", previous.get("commit", ""))
        was = entry.get("source") or git("rev-parse", f"{run_at}:{mod.replace('.', '/')}.py")
        if was and was == source_of(mod):
            out[mod] = {**entry, "run_at": run_at, "source": was}
            survivors += [v for v in previous.get("survivors", []) if module_of(v["name"]) == mod]
    return out, survivors


def summarize() -> dict:
    st = statuses()
    if not st:
        raise SystemExit(f"no mutmut results under {MUTANTS}: run python scripts/mutation.py")
    previous = json.loads(SUMMARY.read_text()) if SUMMARY.is_file() else {}
    keep, kept_survivors = carried(previous, st)
    eq = tomllib.loads(EQUIVALENT.read_text()) if EQUIVALENT.is_file() else {}
    since = eq.pop("killed_since", {})  # survivors that a test added after the run kills
    reasons = {n: r for section in eq.values() for n, r in section.items()}
    survivors = []
    for name, s in st.items():
        if s == "survived":
            survivors.append({"name": name, "diff": diff(name), "equivalent": reasons.get(name),
                              "killed_since": since.get(name)})
    commit = git("rev-parse", "--short", "HEAD")
    modules = {}
    for mod in sorted({module_of(n) for n in st} | set(keep)):
        if mod in keep:
            modules[mod] = keep[mod]
            for v in kept_survivors:  # today's reasons, as for this run's survivors
                if module_of(v["name"]) == mod:
                    survivors.append({**v, "equivalent": reasons.get(v["name"]),
                                      "killed_since": since.get(v["name"])})
            continue
        c = Counter(s for n, s in st.items() if module_of(n) == mod)
        n_eq = sum(1 for v in survivors if module_of(v["name"]) == mod and v["equivalent"])
        total = sum(c.values())
        live = total - n_eq - c["no tests"] - c["not checked"]
        modules[mod] = {**dict(c), "mutants": total, "equivalent": n_eq,
                        "score": (c["killed"] + c["timeout"]) / live if live else None,
                        "run_at": commit, "source": source_of(mod)}
    survivors.sort(key=lambda v: v["name"])
    tot = Counter()
    for m in modules.values():
        tot.update({k: v for k, v in m.items() if isinstance(v, int)})
    live = tot["mutants"] - tot["equivalent"] - tot["no tests"] - tot["not checked"]
    all_ = {**dict(tot), "score": (tot["killed"] + tot["timeout"]) / live if live else None}
    unexplained = [v["name"] for v in survivors
                   if not v["equivalent"] and not v.get("killed_since")]
    return {"commit": commit, "modules": modules, "all": all_, "survivors": survivors,
            "unexplained": unexplained, "stale_reasons": sorted((set(reasons) | set(since)) - set(
                v["name"] for v in survivors))}


def render(s: dict, note: str = "") -> str:
    keys = ("mutants", "killed", "timeout", "survived", "equivalent", "no tests", "not checked")
    lines = ["# Mutation testing of the core math", "",
             "Written by `python scripts/mutation.py` (mutmut, pyproject's `[tool.mutmut]`) at "
             f"{s['commit']}. Score: (killed + timeout) / (mutants - equivalent - no tests); "
             f"the goal is {GOAL:.0%}. The reasons for the equivalent mutants are "
             "docs/mutation_equivalent.toml." + (f" {note}" if note else ""), "",
             "A module whose source has not changed since an earlier run is not checked again: "
             "its row comes from that run (the commit in *checked at*).", "",
             "| module | " + " | ".join(keys) + " | score | checked at |",
             "|---|" + "---|" * (len(keys) + 2)]
    for mod, m in [*s["modules"].items(), ("all", s["all"])]:
        score = "-" if m["score"] is None else f"{m['score']:.1%}"
        if m.get("not checked") and m["score"] is not None:
            score += " (of those checked)"
        lines.append(f"| {mod} | " + " | ".join(str(m.get(k, 0)) for k in keys)
                     + f" | {score} | {m.get('run_at', '')} |")
    unrun = [mod for mod, m in s["modules"].items() if m.get("not checked")]
    if unrun:
        lines += ["", f"**Not complete:** {s['all'].get('not checked', 0)} mutants are not "
                  f"checked yet ({', '.join(unrun)}): run `python scripts/mutation.py --only "
                  "'<module>*'` for them."]
    lines += ["", "## The surviving mutants", ""]
    for v in s["survivors"]:
        why = v["equivalent"] or (
            f"not equivalent; killed by `{v['killed_since']}`, a test added after this run "
            "(scored as a survivor here; `python scripts/mutation.py --verify` checks it)"
            if v.get("killed_since") else "**not explained: a test should kill it**")
        lines += [f"- `{v['name']}`: {why}", "", "  ```diff",
                  *("  " + ln for ln in v["diff"].splitlines()), "  ```", ""]
    return "\n".join(lines) + "\n"


def verify(killed: dict[str, str]) -> int:
    """Each ``{mutant name: test id}`` of ``[killed_since]`` (tests added after the run that
    left the mutant alive): in a copy of the repository, ``mutmut apply`` the mutant and run
    the test, which must fail; the tree here is left as it is. Returns the number that the
    test does not kill."""
    import tempfile

    missed = 0
    for name, test in killed.items():
        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / "repo"
            shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(
                ".venv", ".git", "runs", "__pycache__", "*.egg-info"))
            subprocess.run([mutmut(), "apply", name], cwd=copy, check=True,
                           capture_output=True)
            rc = subprocess.call([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p",
                                  "no:cacheprovider", "-o", "pythonpath=.", test], cwd=copy,
                                 env={**os.environ, "PYTHONPATH": str(copy)},
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        ok = rc != 0
        missed += not ok
        print(f"{'killed' if ok else 'NOT KILLED'}: {name} by {test}")
    return missed


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--summary", action="store_true", help="only summarize mutants/")
    p.add_argument("--verify", action="store_true",
                   help="apply each mutant of docs/mutation_equivalent.toml's [killed_since] "
                        "to a copy of the repository and check that its test fails")
    p.add_argument("--children", type=int, default=os.cpu_count() or 2)
    p.add_argument("--note", default="", help="a sentence for the summary's header")
    p.add_argument("--only", nargs="*", default=(), metavar="PATTERN",
                   help="mutant-name patterns to run (default: all), e.g. "
                        "'kagt_jax.model.graph*'; the summary covers what has run")
    a = p.parse_args(argv)
    if a.verify:
        return 1 if verify(tomllib.loads(EQUIVALENT.read_text()).get("killed_since", {})) else 0
    if not a.summary:
        rc = run(a.children, a.only)
        if rc != 0:
            print(f"mutmut run exited {rc}", file=sys.stderr)
            return rc
    s = {**summarize(), "note": a.note}
    SUMMARY.parent.mkdir(parents=True, exist_ok=True)
    SUMMARY.write_text(json.dumps(s, indent=1) + "\n")
    DOC.write_text(render(s, a.note))
    print(render(s, a.note).split("## The surviving")[0])
    if s["unexplained"]:
        print(f"{len(s['unexplained'])} surviving mutants have no reason in {EQUIVALENT}")
    return 0 if s["all"]["score"] is not None and s["all"]["score"] >= GOAL else 1


if __name__ == "__main__":
    sys.exit(main())
