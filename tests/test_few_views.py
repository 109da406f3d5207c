"""The few-view guard (bench/few_views.py) and the few-view protocol (``bench run --views N``,
bench/view_subset.py), docs/stereo.md."""
import json

from bench.dataset import read_aoi
from bench.few_views import MIN_TRAIN_VIEWS, MIN_WIDEST_DEG, few_view_line
from methods.view_geometry import spread_views
from tests.test_view_geometry import _View

AOI = "SYN_SUBURB"


def test_the_guard_fires_for_three_narrow_views():
    triplet = [_View("nadir", 1.0, 0.0), _View("fore", 6.0, 0.0), _View("aft", 6.0, 180.0)]
    line = few_view_line("TRIPLET", triplet)
    assert line is not None and "\n" not in line
    assert line.startswith("TRIPLET: ")
    assert f"3 training view(s), fewer than {MIN_TRAIN_VIEWS}" in line
    assert f"widest convergence 12.0 deg, under {MIN_WIDEST_DEG:g}" in line
    assert "eogs-stereo" in line and "cars" in line


def test_the_guard_names_only_what_is_short():
    many_narrow = [_View(f"v{k}", 1.0 + k, 60.0 * k) for k in range(6)]  # all within ~12 deg
    line = few_view_line("A", many_narrow)
    assert "widest convergence" in line and "training view(s)" not in line
    few_wide = [_View("a", 0.0, 0.0), _View("b", 20.0, 0.0), _View("c", 20.0, 180.0)]
    line = few_view_line("B", few_wide)
    assert "3 training view(s)" in line and "widest convergence" not in line
    enough = [_View(f"w{k}", 20.0, 72.0 * k) for k in range(5)]  # 5 views, ~38 deg apart
    assert few_view_line("C", enough) is None


def test_the_guard_is_silent_on_the_built_in_aois(tiny_root):
    for aoi in ("SYN_SUBURB", "SYN_DOWNTOWN", "SYN_HILLSIDE", "SYN_LAYERED"):
        scene = read_aoi(tiny_root, aoi, with_truth=False, pixels=False)
        assert few_view_line(aoi, scene.train_views) is None


def _keep_train(root, aoi, n):
    """Keep the AOI's first ``n`` training images for training, the others join the test split."""
    train, test = (root / "rpcs" / aoi / f"{s}.txt" for s in ("train", "test"))
    names = train.read_text().split()
    train.write_text("\n".join(names[:n]) + "\n")
    test.write_text("\n".join(test.read_text().split() + names[n:]) + "\n")
    return names[:n]


def test_data_verify_warns_for_a_triplet_and_not_for_the_others(tiny_copy, capsys):
    from bench.cli import main

    _keep_train(tiny_copy, AOI, 3)
    code = main(["data", "verify", "--data-root", str(tiny_copy)])
    out = capsys.readouterr().out
    warnings = [line for line in out.splitlines() if "warning:" in line]
    assert len(warnings) == 1 and f"{AOI}: few views" in warnings[0], out
    assert "3 training view(s)" in warnings[0]
    assert code == 0  # a warning, not a problem


def _run(args, capsys):
    from bench.cli import main

    code = main(["run", *args])
    return code, capsys.readouterr().err


def test_views_trains_on_the_spread_views_and_records_them(tiny_root, tmp_path, capsys):
    from bench import records

    base = ["--methods", "eogs", "--aois", AOI, "--data-root", str(tiny_root), "--preset",
            "tiny", "--set", "iterations=2", "--out", str(tmp_path)]
    code, err = _run(base + ["--views", "3"], capsys)
    assert code == 0, err
    guard = [line for line in err.splitlines() if "few views for the photometric methods" in line]
    assert len(guard) == 1 and "3 training view(s)" in guard[0]
    code, err = _run(base, capsys)
    assert code == 0, err
    assert "few views" not in err  # all six training views: silent
    recs = {lr.record.get("views") or 0: lr for lr in records.load_records(tmp_path)}
    assert set(recs) == {3, 0}
    scene = read_aoi(tiny_root, AOI, with_truth=False, pixels=False)
    want = sorted(v.name for v in spread_views(scene.train_views, 3))
    assert sorted(recs[3].record["train_views"]) == want
    assert recs[3].folder != recs[0].folder  # N is in the run hash
    assert "train_views" not in json.loads((recs[0].folder / "record.json").read_text())


def test_views_over_the_training_views_is_one_line(tiny_root, tmp_path, capsys):
    code, err = _run(["--methods", "eogs", "--aois", AOI, "--data-root", str(tiny_root),
                      "--preset", "tiny", "--views", "50", "--out", str(tmp_path)], capsys)
    assert code == 2
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and "--views 50" in lines[0] and AOI in lines[0]
    assert not list(tmp_path.rglob("record.json"))


def test_a_negative_view_count_is_one_line(tiny_root, tmp_path, capsys):
    code, err = _run(["--methods", "eogs", "--aois", AOI, "--data-root", str(tiny_root),
                      "--preset", "tiny", "--views", "-1", "--out", str(tmp_path)], capsys)
    assert code == 2 and "--views -1" in err
