"""Fault probe: bad input and interrupted runs, end to end through the CLIs.

    kagt-fault-probe [--out docs/fault_probe.md] [--only SUBSTRING] [--ci]
    python scripts/fault_probe.py ...   (the same)

Each case sets up its files in a temporary folder, runs ``bin/train.py`` or ``bin/eval.py``
as a user would and checks the exit code and the message. Verdicts: ``ok`` (the expected
exit code and message), ``TRACEBACK`` (a Python traceback reached the user), ``SILENT``
(exit 0 where an error was due: silently wrong), ``UNCLEAR`` (an error, but not the expected
one). Prints a table case -> exit code -> message -> verdict; exits 1 unless every case is
``ok``. All cases take a few minutes (each case is a fresh process; small data and 1-2
epochs); ``--ci`` runs the subset ``tests/repro/test_fault_probe.py`` runs in CI (one case of each
kind, marked ``ci``).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kagt_jax.data import resolve_data_root
from kagt_jax.model.weights import default_weights_dir

REPO = Path(__file__).resolve().parents[2]


# The library commands the probe drives.
MODULES = {"train": "kagt_jax.commands.train", "eval": "kagt_jax.commands.eval"}


def _command(name: str) -> list[str]:
    """``bin/<name>.py`` of this checkout, as a user runs it (or the module's ``cli``)."""
    script = REPO / "bin" / f"{name}.py"
    if script.is_file():
        return [sys.executable, str(script)]
    return [sys.executable, "-c", f"import sys; from {MODULES[name]} import cli; "
            "sys.exit(cli())"]


TRAIN = _command("train")
EVAL = _command("eval")
# The small run: configs/smoke.toml's shapes, which the test suite's runs share (one compile
# each in the suite's compilation cache); flags alone where the probe runs without a checkout.
SMOKE_TOML = REPO / "configs" / "smoke.toml"
# Three epochs at lr 0.05: the validation loss goes down, up (1.53, 0.97, 1.42 on ETH), so the
# small run's best checkpoint (1) is not its newest (2).
# One device: the probe is about bad input and interrupted runs, and two devices compile every
# program twice (bin/train.py's default, two on two cores, runs in tests/lib/test_own_data.py).
SMALL = (["--scene", "eth", "--quiet", "--devices", "1"]
         + (["--config", str(SMOKE_TOML)] if SMOKE_TOML.is_file()
            else ["--max-train-windows", "48"])
         + ["--epochs", "3", "--lr", "0.05"])


@dataclass
class Case:
    name: str
    cmd: list
    code: int  # expected exit code
    pattern: str  # expected in stdout+stderr (regex)
    setup: object = None  # fn(tmp) -> None, run before
    env: dict | None = None  # added to the environment of the command
    # in the subset CI runs (tests/repro/test_fault_probe.py): the refusals, one of each kind, and
    # the small run they copy. What a run does after a refusal (--resume-from best, a resume
    # after a kill before epoch 0, evaluating the run) is checked in-process by
    # tests/lib/test_faults.py and tests/repro/test_results.py, and here by the full probe only.
    ci: bool = False


def _data_root(tmp: Path, name: str, edit) -> Path:
    """A copy of eth's test split under ``tmp/<name>`` with the first file edited."""
    src = resolve_data_root() / "eth"
    root = tmp / name
    for split in ("test",):
        d = root / "eth" / split
        d.mkdir(parents=True)
        for f in sorted((src / split).glob("*.txt")):
            shutil.copyfile(f, d / f.name)
        first = sorted(d.glob("*.txt"))[0]
        first.write_bytes(edit(first.read_bytes()))
    return root


def _replace_line(n: int, new: bytes):
    def edit(raw: bytes) -> bytes:
        lines = raw.split(b"\n")
        lines[n - 1] = new
        return b"\n".join(lines)
    return edit


def _flip_bit(folder: Path) -> None:
    f = max((p for p in folder.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    b = bytearray(f.read_bytes())
    b[len(b) // 2] ^= 0x04
    f.write_bytes(bytes(b))


def cases(tmp: Path) -> list[Case]:
    run = tmp / "run"  # one small finished run, shared by several cases (made first)
    wdir = tmp / "weights"
    c = []
    add = lambda *a, **k: c.append(Case(*a, **k))
    add("train: a small run", TRAIN + SMALL + ["--workdir", str(run)], 0, r"done in", ci=True)
    add("eval: the small run", EVAL + ["--run", str(run), "--scene", "eth", "--samples", "5"], 0,
        r"Table 1")
    # -- flags
    for flag, val, pat in (("--samples", "0", "--samples must be >= 1"),
                           ("--samples", "-3", "--samples must be >= 1"),
                           ("--samples", "100000", "GiB"),
                           ("--repeats", "0", "--repeats must be >= 1")):
        add(f"eval {flag} {val}", EVAL + ["--scene", "eth", flag, val], 2, pat,
            ci=(flag, val) == ("--samples", "0"))
    add("eval --weights none --no-baselines", EVAL + ["--weights", "none", "--no-baselines"], 2,
        "nothing to evaluate")
    add("eval --json <folder>", EVAL + ["--scene", "eth", "--json", str(tmp)], 2, "is a folder")
    add("eval unknown scene", EVAL + ["--scene", "mars"], 2, r"scene\(s\) mars not found under")
    add("eval missing data root", EVAL + ["--scene", "eth", "--data-root", str(tmp / "nope")],
        2, "not found. Looked in", ci=True)
    for flag, val, pat in (("--epochs", "0", "train.epochs must be"),
                           ("--epochs", "-1", "train.epochs must be"),
                           ("--alpha", "-1", "train.alpha must be"),
                           ("--alpha", "nan", "train.alpha must be"),
                           ("--max-train-windows", "0", "max_train_windows must be"),
                           ("--max-train-windows", "-5", "max_train_windows must be"),
                           ("--devices", "0", "--devices: must be")):
        args = SMALL[:-4] + ["--lr", "0.05"] if flag == "--epochs" else SMALL
        if flag == "--max-train-windows":
            args = ["--scene", "eth", "--epochs", "1", "--quiet"]
        add(f"train {flag} {val}", TRAIN + args + [flag, val, "--workdir", str(tmp / "w")], 2,
            pat, ci=(flag, val) == ("--alpha", "nan"))
    # -- config files
    for name, text, pat in (("epochs = \"ten\"", '[train]\nepochs = "ten"\n',
                             "epochs: must be a whole number"),
                            ("batch_size = 0", "[train]\nbatch_size = 0\n",
                             "train.batch_size must be"),
                            ("checkpoint_every = 0", "[train]\ncheckpoint_every = 0\n",
                             "checkpoint_every must be"),
                            ("not TOML", "[train\nepochs=", "invalid TOML"),
                            ("unknown key", "[train]\nepoch = 3\n", "unknown key 'epoch'")):
        p = tmp / f"cfg{len(c)}.toml"
        wd = tmp / f"never{len(c)}"
        add(f"config {name}", TRAIN + ["--config", str(p), "--scene", "eth", "--workdir",
                                       str(wd)], 2, pat,
            setup=(lambda t, p=p, text=text: p.write_text(text)), ci=name == "unknown key")
    # -- run folders
    bad_json = tmp / "bad_json"
    add("eval --run: config.json not JSON", EVAL + ["--run", str(bad_json), "--scene", "eth"],
        2, r"config.json: not valid JSON",
        setup=lambda t: (shutil.copytree(run, bad_json),
                         (bad_json / "config.json").write_text("{oops")))
    bad_field = tmp / "bad_field"
    add("eval --run: config.json wrong field", EVAL + ["--run", str(bad_field), "--scene", "eth"],
        2, r"edited after the run was trained: model\.feat",
        setup=lambda t: (shutil.copytree(run, bad_field),
                         (bad_field / "config.json").write_text(
                             (run / "config.json").read_text().replace('"feat": 5',
                                                                       '"feat": 7'))))
    flipped = tmp / "flipped"
    add("eval --run: one bit flipped in the best checkpoint", EVAL + ["--run", str(flipped),
                                                                      "--scene", "eth"], 2,
        r"checkpoints/1 is damaged",
        setup=lambda t: (shutil.copytree(run, flipped), _flip_bit(flipped / "checkpoints" / "1")),
        ci=True)
    nock = tmp / "nock"
    add("eval --run: checkpoints/ missing", EVAL + ["--run", str(nock), "--scene", "eth"], 2,
        r"checkpoints/1 is missing",
        setup=lambda t: (shutil.copytree(run, nock), shutil.rmtree(nock / "checkpoints")))
    add("train --resume: empty folder", TRAIN + SMALL + ["--workdir", str(tmp / "empty"),
                                                         "--resume"], 2, "holds no run")
    nockpt = tmp / "nockpt"
    add("train --resume: checkpoints/ missing", TRAIN + SMALL + ["--workdir", str(nockpt),
                                                                 "--resume"], 2,
        "holds no committed checkpoint",
        setup=lambda t: (shutil.copytree(run, nockpt), shutil.rmtree(nockpt / "checkpoints")))
    add("train --resume: other config", TRAIN + SMALL + ["--workdir", str(run), "--resume",
                                                         "--alpha", "0.5"], 2,
        r"differs from the run's config.json \(train.alpha\)")
    add("train: folder already holds a run", TRAIN + SMALL + ["--workdir", str(run)], 2,
        "already holds a run; continue it \\(--resume")
    dmg = tmp / "dmg"
    add("train --resume: damaged latest", TRAIN + SMALL + ["--workdir", str(dmg), "--resume"],
        2, r"is damaged.*--resume-from best",
        setup=lambda t: (shutil.copytree(run, dmg), _flip_bit(dmg / "checkpoints" / "2")),
        ci=True)
    add("train --resume --resume-from best", TRAIN + SMALL + ["--workdir", str(dmg), "--resume",
                                                              "--resume-from", "best"], 0,
        "done in")
    # -- weights files
    add("eval --weights-dir: truncated npz", EVAL + ["--scene", "eth", "--weights-dir",
                                                     str(wdir)], 2, "not a readable npz",
        setup=lambda t: _weights(wdir, truncate=True))
    wdir2 = tmp / "weights2"
    add("eval --weights-dir: not a zip", EVAL + ["--scene", "eth", "--weights-dir", str(wdir2)],
        2, "not a readable npz", setup=lambda t: _weights(wdir2, truncate=False))
    # -- data files
    for name, edit, code, pat in (
            ("1e39 in a data file", _replace_line(3, b"780.0\t1.0\t1e39\t2.0"), 2, "float32"),
            ("a non-UTF-8 byte", _replace_line(2, b"# caf\xe9"), 2, r":2: not UTF-8"),
            ("a UTF-8 BOM", lambda r: b"\xef\xbb\xbf" + r, 0, "Table 1"),
            ("a malformed line", _replace_line(4, b"1 2 3"), 2, r"\.txt:4: expected 4 fields"),
            ("a frame off the grid", _replace_line(5, b"785.5\t999.0\t1.0\t1.0"), 0,
             r"warning: \S+\.txt:5: frame 785.5 is off the file's grid")):
        root = tmp / f"data{len(c)}"
        add(f"eval: {name}", EVAL + ["--scene", "eth", "--data-root", str(root), "--samples",
                                     "5", "--no-baselines"], code, pat,
            setup=(lambda t, root=root, edit=edit: _data_root(root.parent, root.name, edit)),
            ci=name == "a malformed line")
    # -- issue 20: overflowing coordinates, edited configs, unverified checkpoints, dtypes
    root = tmp / "data_far"
    add("eval: 1e30 m in a data file", EVAL + ["--scene", "eth", "--data-root", str(root),
                                             "--samples", "5"], 2,
        r"\.txt:3: position beyond 1e\+07 m",
        setup=lambda t: _data_root(t, "data_far", _replace_line(3, b"9760 180.0 1e30 -6.7")))
    edited = tmp / "edited"
    add("eval --run: config.json edited (reshape)", EVAL + ["--run", str(edited), "--scene",
                                                           "eth"], 2,
        r"edited after the run was trained: model\.reshape",
        setup=lambda t: (shutil.copytree(run, edited), (edited / "config.json").write_text(
            (run / "config.json").read_text().replace('"reference"', '"transpose"'))))
    nosums = tmp / "nosums"
    add("eval --run: checksums/ deleted, best flipped", EVAL + ["--run", str(nosums),
                                                               "--scene", "eth"], 2,
        r"has no checksum file",
        setup=lambda t: (shutil.copytree(run, nosums), shutil.rmtree(nosums / "checksums"),
                         _flip_bit(nosums / "checkpoints" / "1")))
    wdir3 = tmp / "weights3"
    add("eval --weights-dir: strings in an array", EVAL + ["--scene", "eth", "--weights-dir",
                                                          str(wdir3)], 2,
        r"'tpcnns\.2\.bias' holds <U\d+ values", setup=lambda t: _string_weights(wdir3))
    pcache = {"KAGT_CACHE_DIR": str(tmp / "pcache")}
    peval = EVAL + ["--scene", "eth", "--samples", "5", "--no-baselines"]
    add("eval: a poisoned data-cache entry", peval, 0, r"does not match its digest",
        setup=lambda t: _poison_cache(peval, pcache), env=pcache)
    uncommitted = tmp / "uncommitted"
    add("train --resume: killed before epoch 0 was committed", TRAIN + SMALL +
        ["--workdir", str(uncommitted), "--resume"], 0,
        r"no epoch was committed yet; starting from epoch 0",
        setup=lambda t: _uncommit(run, uncommitted))
    add("train --resume: missing folder", TRAIN + SMALL + ["--workdir", str(tmp / "nowhere"),
                                                           "--resume"], 2, "holds no run")
    # (warnings: one line each, "warning: <file>:<line>: ...")
    # -- the lock (a trainer holding the folder: a child process that keeps the lock)
    return c


def _weights(d: Path, truncate: bool) -> None:
    d.mkdir(parents=True, exist_ok=True)
    src = default_weights_dir() / "social_stgcnn_eth.npz"
    raw = src.read_bytes()
    (d / "social_stgcnn_eth.npz").write_bytes(raw[: len(raw) // 2] if truncate else b"hello")


def _poison_cache(cmd: list, env: dict) -> None:
    """Fill the cache with one evaluation, then scale every entry's positions by 1.5."""
    subprocess.run(cmd, capture_output=True, cwd=REPO, env={**os.environ, **env}, timeout=900)
    for f in Path(env["KAGT_CACHE_DIR"]).glob("*.npz"):
        with np.load(f) as z:
            d = {k: z[k] for k in z.files}
        d["pos"], d["rel"] = d["pos"] * 1.5, d["rel"] * 1.5
        np.savez(f, **d)


def _uncommit(run: Path, dest: Path) -> None:
    """A copy of ``run`` as a kill after epoch 0's row and the save of its checkpoint, before
    the checkpoint was committed (its checksum written)."""
    shutil.copytree(run, dest)
    rows = (dest / "metrics.jsonl").read_text().splitlines(keepends=True)
    (dest / "metrics.jsonl").write_text(rows[0])
    (dest / "best.json").unlink()
    shutil.rmtree(dest / "checksums")
    (dest / ".lock").unlink(missing_ok=True)


def _string_weights(d: Path) -> None:
    d.mkdir(parents=True, exist_ok=True)
    with np.load(default_weights_dir() / "social_stgcnn_eth.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["tpcnns.2.bias"] = np.array([str(i) for i in range(12)])
    np.savez(d / "social_stgcnn_eth.npz", **arrays)


def lock_case(tmp: Path) -> tuple[str, int, str, str]:
    """A second trainer on a folder whose lock another live process holds."""
    wd = tmp / "locked"
    holder = subprocess.Popen([sys.executable, "-c",
                               "import time; from kagt_jax.training.rundir import RunDir; "
                               f"r = RunDir({str(wd)!r}); r.lock(); print('ok', flush=True); "
                               "time.sleep(300)"], stdout=subprocess.PIPE, text=True, cwd=REPO)
    holder.stdout.readline()
    try:
        p = subprocess.run(TRAIN + SMALL + ["--workdir", str(wd)], capture_output=True,
                           text=True, cwd=REPO, timeout=600)
    finally:
        holder.kill()
        holder.wait()
    out = p.stdout + p.stderr
    return "train: second trainer on a locked folder", p.returncode, out, verdict(
        p.returncode, out, 2, rf"in use by another trainer \(pid {holder.pid}\)")


def verdict(rc: int, out: str, code: int, pattern: str) -> str:
    if "Traceback (most recent call last)" in out:
        return "TRACEBACK"
    if rc == code and re.search(pattern, out, re.S):
        return "ok"
    if rc == 0 and code != 0:
        return "SILENT"
    return "UNCLEAR"


def message(out: str) -> str:
    lines = [x for x in out.splitlines() if x.strip() and "WARNING" not in x
             and "Warning" not in x[:40]]
    err = [x for x in lines if x.startswith("error:") or "warning" in x.lower()]
    return ((err or lines or [""])[-1])[:110]


def run_cases(only: str | None = None, ci: bool = False, echo=None) -> list[tuple]:
    """Run the cases (those whose name contains ``only``; the ``ci`` subset) and the lock
    case; returns ``[(name, exit code, message, verdict)]``. ``echo(line)`` sees each verdict
    as it comes."""
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for case in cases(tmp):
            if case.name.startswith("train: a "):
                pass  # the small run every run-folder case copies
            elif (only and only not in case.name) or (ci and not case.ci):
                continue
            if case.setup:
                case.setup(tmp)
            env = {**os.environ, **case.env} if case.env else None
            p = subprocess.run(case.cmd, capture_output=True, text=True, cwd=REPO, timeout=900,
                               env=env)
            out = p.stdout + p.stderr
            rows.append((case.name, p.returncode, message(out),
                         verdict(p.returncode, out, case.code, case.pattern)))
            if echo:
                echo(f"{rows[-1][3]:<9} {case.name}")
        if not only or only in "locked":
            name, rc, out, v = lock_case(tmp)
            rows.append((name, rc, message(out), v))
            if echo:
                echo(f"{v:<9} {name}")
    return rows


def table(rows: list[tuple]) -> str:
    w = max(len(r[0]) for r in rows)
    lines = [f"| {'case':<{w}} | exit | message | verdict |", f"|{'-' * (w + 2)}|---|---|---|"]
    lines += [f"| {n:<{w}} | {rc} | {m.replace('|', '/')} | {v} |" for n, rc, m, v in rows]
    counts = {}
    for r in rows:
        counts[r[3]] = counts.get(r[3], 0) + 1
    summary = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    return "\n".join(lines) + f"\n\n{len(rows)} cases: {summary}\n"


def cli(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", default=None, help="also write the table (markdown) here")
    ap.add_argument("--only", default=None, help="run the cases whose name contains this")
    ap.add_argument("--ci", action="store_true", help="only the subset CI runs")
    a = ap.parse_args(argv)
    rows = run_cases(a.only, a.ci, echo=lambda line: print(line, flush=True))
    text = table(rows)
    print(text)
    if a.out:
        Path(a.out).write_text("# Fault probe\n\nWritten by `python scripts/fault_probe.py "
                               f"--out {a.out}`.\n\n" + text)
    return 0 if all(r[3] == "ok" for r in rows) else 1
