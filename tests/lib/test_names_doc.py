"""docs/names.md covers every pretrained model and every run-folder tag that is committed."""

from pathlib import Path

from kagt_jax.evaluation.sources import ALIASES, PRETRAINED
from kagt_jax.names import RunName

REPO = Path(__file__).resolve().parents[2]


def test_every_model_name_and_run_tag_is_in_the_names_table():
    text = (REPO / "docs" / "names.md").read_text()
    for name in [*PRETRAINED, *ALIASES, "social-stgcnn"]:
        assert f"`{name}`" in text, f"docs/names.md lacks the model {name}"
    tags = {rn.tag for f in (REPO / "results" / "runs").iterdir()
            if (rn := RunName.parse(f.name)) is not None and rn.tag}
    assert tags, "no tagged run found: the test reads the wrong folder"
    for tag in tags:
        assert f"| `{tag}` |" in text, f"docs/names.md lacks the run-folder tag {tag}"


def test_no_run_is_committed_twice():
    """Two folders with byte-identical best checkpoints are one training stored twice."""
    import hashlib

    seen: dict[str, str] = {}
    for f in sorted((REPO / "results" / "runs").glob("*/best.npz")):
        h = hashlib.sha256(f.read_bytes()).hexdigest()
        assert h not in seen, f"{f.parent.name} and {seen[h]} hold the same checkpoint"
        seen[h] = f.parent.name
