import numpy as np
import pytest

from kagt_jax.config import SCENES, DataConfig
from kagt_jax.data import (
    DataError,
    load_split,
    make_batch,
    parse_trajectory_text,
    resolve_data_root,
    train_plan,
    windows_from_rows,
)

# READING section 1: windows / pedestrian-windows / max N from the reference loader.
COUNTS = {
    ("eth", "train"): (2785, 29809, 57), ("eth", "val"): (660, 5349, 42),
    ("eth", "test"): (70, 181, 5),
    ("hotel", "train"): (2594, 29152, 57), ("hotel", "val"): (621, 5136, 42),
    ("hotel", "test"): (301, 1053, 8),
    ("univ", "train"): (2076, 9231, 14), ("univ", "val"): (530, 2708, 13),
    ("univ", "test"): (947, 24334, 57),
    ("zara1", "train"): (2322, 28010, 57), ("zara1", "val"): (605, 5118, 42),
    ("zara1", "test"): (602, 2253, 14),
    ("zara2", "train"): (2112, 25507, 57), ("zara2", "val"): (501, 4173, 42),
    ("zara2", "test"): (921, 5833, 14),
}


@pytest.mark.parametrize("scene,split", sorted(COUNTS))
def test_counts_match_reference_loader(scene, split):
    s = load_split(scene, split)
    assert (s.num_windows, s.num_peds, s.max_n) == COUNTS[(scene, split)]
    # Relative displacements: rel[0] = 0 and rel[t] = pos[t] - pos[t-1] on real pedestrians.
    assert np.all(s.rel[:, 0] == 0)
    m = s.mask[:, None, :, None] > 0
    d = np.where(m, s.pos[:, 1:] - s.pos[:, :-1] - s.rel[:, 1:], 0)
    assert np.abs(d).max() < 1e-4
    assert np.all(s.pos[~np.broadcast_to(m, s.pos.shape)] == 0)


def _toy_rows():
    rows = []
    for f in range(25):  # ped 1 and 2 in all 25 frames, ped 3 only in frames 0..19
        rows.append((f * 10, 1, 0.1 * f, 0.0))
        rows.append((f * 10, 2, 0.0, 0.2 * f))
        if f < 20:
            rows.append((f * 10, 3, 1.0, 1.0 + 0.05 * f))
    rows.append((250, 7, 5.0, 5.0))  # a lone pedestrian in an extra frame
    return np.array(rows, dtype=np.float64)


def test_windowing_toy():
    pos, counts, starts = windows_from_rows(_toy_rows(), 20, 2)
    # 26 unique frames -> starts 0..6; ped 3 only in window 0; window 6 holds frame 250 where
    # peds 1, 2 are absent, so only starts 0..5 have >= 2 full pedestrians.
    assert starts.tolist() == [0, 1, 2, 3, 4, 5]
    assert counts.tolist() == [3, 2, 2, 2, 2, 2]
    np.testing.assert_allclose(pos[0, :, 0], 0.1 * np.arange(20), atol=1e-9)
    np.testing.assert_allclose(pos[2, :, 1], np.round(1.0 + 0.05 * np.arange(20), 4))


def test_any_whitespace_and_row_order_give_same_windows():
    rows = _toy_rows()
    text_tabs = "\n".join("\t".join(f"{v:g}" for v in r) for r in rows)
    rng = np.random.default_rng(0)
    shuffled = rows[rng.permutation(len(rows))]
    text_spaces = "\n".join("  ".join(f"{v:g}" for v in r) + " " for r in shuffled)
    a = windows_from_rows(parse_trajectory_text(text_tabs, "a"))
    b = windows_from_rows(parse_trajectory_text(text_spaces, "b"))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_malformed_line_names_file_line_and_text():
    with pytest.raises(DataError, match=r"bad\.txt:2: .*'10\\t1\\t2\.0'"):
        parse_trajectory_text("0\t1\t1.0\t2.0\n10\t1\t2.0\n", "bad.txt")
    with pytest.raises(DataError, match=r"bad\.txt:3: not a number in '20 1 x 3'"):
        parse_trajectory_text("0 1 1 2\n10 1 2 2\n20 1 x 3\n", "bad.txt")
    with pytest.raises(DataError, match=r"dup\.txt:2: duplicate row"):
        parse_trajectory_text("0 1 1 2\n0 1 1 2\n", "dup.txt")


def test_malformed_file_in_split_names_path(tmp_path):
    d = tmp_path / "hotel" / "test"
    d.mkdir(parents=True)
    (d / "x.txt").write_text("0 1 1 2\n10 1 2 oops\n")
    with pytest.raises(DataError, match=r"x\.txt:2"):
        load_split("hotel", "test", data_root=tmp_path)


def test_missing_data_root_says_where_and_how(tmp_path, monkeypatch):
    monkeypatch.delenv("KAGT_DATA_ROOT", raising=False)
    missing = tmp_path / "nope"
    with pytest.raises(DataError) as e:
        resolve_data_root(missing)
    msg = str(e.value)
    assert str(missing) in msg and "--data-root" in msg and "KAGT_DATA_ROOT" in msg
    monkeypatch.setenv("KAGT_DATA_ROOT", str(missing))
    with pytest.raises(DataError, match="KAGT_DATA_ROOT"):
        resolve_data_root()


def test_split_without_usable_window_names_split(tmp_path):
    d = tmp_path / "eth" / "val"
    d.mkdir(parents=True)
    (d / "short.txt").write_text("\n".join(f"{f} 1 {f} 0" for f in range(30)))
    with pytest.raises(DataError, match=r"split eth/val has no usable window"):
        load_split("eth", "val", data_root=tmp_path)


def test_cache_roundtrip_and_key(tmp_path):
    cfg = DataConfig(cache_dir=str(tmp_path / "c"))
    a = load_split("eth", "test", cfg)
    files = list((tmp_path / "c").glob("eth-test-*.npz"))
    assert len(files) == 1
    b = load_split("eth", "test", cfg)
    np.testing.assert_array_equal(a.pos, b.pos)
    c = load_split("eth", "test", DataConfig(cache_dir=str(tmp_path / "c"), min_peds=3))
    assert c.num_windows < a.num_windows
    assert len(list((tmp_path / "c").glob("eth-test-*.npz"))) == 2


def test_batches_pad_and_plans_cover_every_window():
    s = load_split("hotel", "test")
    b = make_batch(s, np.array([0, 5, -1]), 16)
    assert b.pos.shape == (3, 20, 16, 2) and b.mask.shape == (3, 16)
    assert b.wmask.tolist() == [1, 1, 0] and b.mask[2].sum() == 0
    assert b.mask[1].sum() == s.n[5]
    buckets = (4, 8, 16, 32, 64)
    for mode in ("bucketed", "mixed"):
        plan = train_plan(s, 128, buckets, seed=3, epoch=1, mode=mode)
        idx = np.concatenate([p[0] for p in plan])
        assert sorted(idx[idx >= 0].tolist()) == list(range(s.num_windows))
        for i, n_pad in plan:
            assert n_pad in buckets and s.n[i[i >= 0]].max() <= n_pad
        flat = lambda p: np.concatenate([i for i, _ in p])
        again = train_plan(s, 128, buckets, seed=3, epoch=1, mode=mode)
        np.testing.assert_array_equal(flat(plan), flat(again))
        other = train_plan(s, 128, buckets, seed=3, epoch=2, mode=mode)
        assert not np.array_equal(flat(plan), flat(other))


def test_formats_commas_tabs_headers_and_extra_columns():
    """The same rows in the formats people have give the same array."""
    from kagt_jax.data import parse_trajectory_text

    want = parse_trajectory_text("10 1 1.5 2.5\n10 2 3.0 4.0\n20 1 1.7 2.6\n", "plain")
    variants = {
        "tabs": "10\t1\t1.5\t2.5\n10\t2\t3.0\t4.0\n20\t1\t1.7\t2.6\n",
        "commas": "10,1,1.5,2.5\n10, 2, 3.0, 4.0\n20,1,1.7,2.6\n",
        "header": "frame,ped,x,y\n10,1,1.5,2.5\n10,2,3.0,4.0\n20,1,1.7,2.6\n",
        "header any order, extra columns": ("# exported\nX Y Frame_ID agent_id speed\n"
                                            "1.5 2.5 10 1 0.3\n3.0 4.0 10 2 0.1\n"
                                            "1.7 2.6 20 1 0.2\n"),
    }
    for name, text in variants.items():
        np.testing.assert_array_equal(parse_trajectory_text(text, name), want, err_msg=name)


def test_format_errors_name_file_and_line():
    from kagt_jax.data import DataError, parse_trajectory_text

    with pytest.raises(DataError, match=r"h.csv:1: header .* has no 'ped' column"):
        parse_trajectory_text("frame,x,y\n1,2,3\n", "h.csv")
    with pytest.raises(DataError, match=r"h.csv:3: expected 5 fields \(the header's 5\)"):
        parse_trajectory_text("frame,ped,x,y,v\n1,2,3,4,5\n2,2,3,4\n", "h.csv")
    with pytest.raises(DataError, match=r"h.csv:2: not a number"):
        parse_trajectory_text("frame ped x y\n1 2 three 4\n", "h.csv")


def test_the_bundled_split_is_complete_and_checked(tmp_path, monkeypatch):
    """The package carries ETH/UCY (kagt_jax/assets/eth_ucy): every path of its SHA256SUMS
    is laid out from files/ with that checksum, nothing from ../shared is needed, and a
    damaged bundled file is refused by name."""
    import hashlib
    import shutil

    from kagt_jax.data import bundled, resolve_data_root

    monkeypatch.delenv("KAGT_DATA_ROOT", raising=False)
    root = bundled.bundled_root(tmp_path / "cache")
    entries = bundled.manifest()
    assert len(entries) == 90 and len({d for d, _ in entries}) == 22
    for digest, rel in entries:
        assert hashlib.sha256((root / rel).read_bytes()).hexdigest() == digest, rel
    from kagt_jax.pretrained import ALL_SCENE

    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == sorted([*SCENES, ALL_SCENE])
    # the all-scenes scene: every scene's own train and val files once, and no test split
    for split in ("train", "val"):
        pooled = {p.name for p in (root / ALL_SCENE / split).iterdir()}
        assert pooled == {p.name for sc in SCENES for p in (root / sc / split).iterdir()}
    assert not (root / ALL_SCENE / "test").exists()
    from kagt_jax.data import resolve_scenes

    assert resolve_scenes(root, "all", "test") == list(SCENES)  # --scene all: the five
    monkeypatch.setenv("KAGT_CACHE_DIR", str(tmp_path / "cache"))
    assert resolve_data_root() == root  # the default root, found without ../shared
    # A bundled file that does not match its checksum is named, and no layout is left.
    fake = tmp_path / "assets"
    shutil.copytree(bundled.ASSETS, fake)
    (fake / "files" / "biwi_hotel.txt").write_text("1\t1\t0\t0\n")
    monkeypatch.setattr(bundled, "ASSETS", fake)
    monkeypatch.setattr(bundled, "MANIFEST", fake / "SHA256SUMS")
    (fake / "SHA256SUMS").write_text((fake / "SHA256SUMS").read_text() + "\n")  # new digest
    with pytest.raises(DataError, match="biwi_hotel.txt: checksum"):
        bundled.bundled_root(tmp_path / "cache2")
    assert not any((tmp_path / "cache2").glob("eth_ucy-*"))


def test_the_bundled_weights_match_their_readme_checksums():
    import hashlib
    import re

    from kagt_jax.model.weights import default_weights_dir

    d = default_weights_dir()
    sums = re.findall(r"^([0-9a-f]{64})  (\S+)$", (d / "README.md").read_text(), re.M)
    assert {n for _, n in sums} >= {f"social_stgcnn_{s}.npz" for s in SCENES}
    for digest, name in sums:
        assert hashlib.sha256((d / name).read_bytes()).hexdigest() == digest, name


def test_eval_min_peds_scores_the_windows_of_pedestrians_alone_too(tmp_path, capsys):
    """``bin/eval.py --min-peds 1`` (the field's other window rule) keeps windows with one
    pedestrian: more windows and pedestrians than the benchmark's 2; 0 is a user error
    (the CLI's exit 2)."""
    import json

    from kagt_jax.commands.eval import main

    got = {}
    for mp in (None, 1):
        out = tmp_path / f"mp{mp}.json"
        argv = ["--baselines", "cv", "--no-compile-cache", "--scene", "eth", "--metrics", "none",
                "--quiet", "--json", str(out)] + ([] if mp is None else ["--min-peds", str(mp)])
        assert main(argv) == 0
        got[mp] = json.loads(out.read_text())["models"]["cv"]["scenes"]["eth"]
    assert got[1]["n_windows"] > got[None]["n_windows"]
    assert got[1]["n_peds"] > got[None]["n_peds"]
    assert got[None]["n_windows"] == load_split("eth", "test").num_windows
    from kagt_jax.errors import UserError

    with pytest.raises(UserError, match="--min-peds must be >= 1"):
        main(["--baselines", "cv", "--scene", "eth", "--min-peds", "0"])
