"""How far XLA's CPU numerics move between instruction sets: the measurement behind the
tolerances of the tests that compare with committed numbers (docs/decisions.md, "Tests on
any CPU").

XLA picks its CPU kernels (vector width, FMA contraction, reduction order) from the
instruction set it may use, so the same program gives slightly different float32 results on
an AVX-512, an AVX2 and an SSE4.2 machine. ``--xla_cpu_max_isa`` makes XLA on a newer CPU
emit code for an older one, so one machine can measure the spread. For each ISA this script
runs, in a fresh process:

- ``parity``: the four reference SGD steps of ``reference_train_steps.npz``, each started
  from the fixture's own state (so one step is measured, not four chained ones): the largest
  absolute difference of the per-window NLL, the loss, each gradient leaf and each leaf after
  the step (the first BatchNorm's ill-conditioned bias apart);
- ``golden``: the golden smoke trainings of ``tests/lib/test_golden.py`` (relative difference of
  every per-epoch loss from the recorded file);
- ``per_ped``: ``eth-base-a0-s0``'s per-pedestrian best-of-20 ADE / FDE against the
  committed ``per_ped.npz``, and the scene mean against ``result.json``.

    python scripts/isa_spread.py                      # native, AVX2, AVX, SSE4_2
    python scripts/isa_spread.py --isas native,AVX2 --out /tmp/isa.json

Writes ``results/isa_spread.json`` (the machine, the jax version and each ISA's numbers) and
prints a table. Takes about four minutes on the 2-core dev box.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _measure() -> dict:
    """Runs inside the child process (XLA_FLAGS already set)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from parity_steps import one_step_deviations
    from test_golden import CASES, GOLDEN, KEYS, _losses

    from kagt_repro.results import add_per_ped, load_per_ped

    out: dict = {"parity": one_step_deviations()}

    want = json.loads(GOLDEN.read_text())
    gold = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, cfg in CASES.items():
            got = _losses(cfg, Path(tmp) / name)
            ref = want["cases"]["base" if name == "base_defaults" else name]
            worst = 0.0
            for g, w in zip(got, ref, strict=True):
                for k in KEYS:
                    if w[k] is not None:
                        a, b = float.fromhex(g[k]), float.fromhex(w[k])
                        worst = max(worst, abs(a - b) / abs(b))
            gold[name] = {"max_rel": worst, "bit_exact": got == ref}
    out["golden"] = gold

    import shutil
    src = REPO / "results" / "runs" / "eth-base-a0-s0"
    with tempfile.TemporaryDirectory() as tmp:
        dst = Path(tmp) / src.name
        dst.mkdir()
        for f in ("best.npz", "config.json", "result.json", "best.json"):
            shutil.copy(src / f, dst / f)
        add_per_ped(dst)
        mine, ref = load_per_ped(dst), load_per_ped(src)
        res = json.loads((src / "result.json").read_text())
        out["per_ped"] = {
            k: {"max_abs": float(np.max(np.abs(mine[k] - ref[k]))),
                "n_differ": int(np.sum(mine[k] != ref[k])), "n": len(ref[k]),
                "mean_abs_vs_result": float(abs(mine[k].mean() - res[k]))}
            for k in ("ade", "fde")}
    del jax, jnp
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--isas", default="native,AVX2,AVX,SSE4_2",
                   help="comma list; 'native' sets no --xla_cpu_max_isa")
    p.add_argument("--out", default=str(REPO / "results" / "isa_spread.json"))
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        print(json.dumps(_measure()))
        return 0
    import jax

    from kagt_jax.provenance import cpu_signature

    # The machine as the golden test names it; its "isa" is the CPU's own (no cap here).
    command = "python scripts/isa_spread.py" + "".join(
        f" {x}" for x in (argv if argv is not None else sys.argv[1:]))
    report = {"machine": {**cpu_signature(), "jax": jax.__version__},
              "command": command, "isas": {}}
    for isa in a.isas.split(","):
        # The child imports the tests' helpers (tests/parity_steps.py, tests/lib/test_golden.py).
        path = os.pathsep.join(filter(None, [str(REPO / "tests"), os.environ.get("PYTHONPATH")]))
        env = dict(os.environ, KAGT_COMPILE_CACHE="off", PYTHONPATH=path)
        flags = [f for f in env.get("XLA_FLAGS", "").split() if "xla_cpu_max_isa" not in f]
        if isa != "native":
            flags.append(f"--xla_cpu_max_isa={isa}")
        env["XLA_FLAGS"] = " ".join(flags)
        r = subprocess.run([sys.executable, __file__, "--child"], env=env, cwd=REPO,
                           capture_output=True, text=True)
        if r.returncode:
            sys.stderr.write(r.stderr)
            return r.returncode
        report["isas"][isa] = json.loads(r.stdout.strip().splitlines()[-1])
        print(f"{isa}: done", flush=True)
    Path(a.out).write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    print(f"\n{report['machine']}")
    print("| ISA | parity NLL | parity loss | grad abs | BN1 bias grad | after abs "
          "| golden max rel | per-ped ADE max abs |")
    print("|---|---|---|---|---|---|---|---|")
    for isa, r in report["isas"].items():
        q = r["parity"]
        print(f"| {isa} | {q['window_nll']:.1e} | {q['loss']:.1e} | {q['grad_abs']:.1e} "
              f"| {q['soft_grad_abs']:.1e} | {q['after_abs']:.1e} "
              f"| {max(v['max_rel'] for v in r['golden'].values()):.1e} "
              f"| {r['per_ped']['ade']['max_abs']:.1e} |")
    print(f"\nwritten {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
