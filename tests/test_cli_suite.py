"""`bench run --suite paper`: the expansion (methods, seeds, AOIs, preset cpu), the order in
which checkpoint-reusing methods follow their source, flags that combine, and --methods refused;
all with --dry-run (nothing trains)."""
import pytest

from bench.cli import main
from bench.suites import SUITES

PAPER = ("eogs", "hlcgs", "hlcgs-no-rm", "hlcgs-no-drc", "hlcgs-no-sls", "dispersion-reg",
         "eogs-replacement", "eogs-eq1", "hlcgs-eq1")


def dry(capsys, *argv):
    code = main(["run", "--dry-run", *map(str, argv)])
    cap = capsys.readouterr()
    rows = [ln.split("\t") for ln in cap.out.splitlines() if ln.startswith(("run\t", "done\t"))]
    return code, rows, cap.err


def test_paper_suite_expands_to_the_whole_protocol_in_dependency_order(tiny_root, tmp_path,
                                                                       capsys):
    assert SUITES["paper"].methods == PAPER
    code, rows, err = dry(capsys, "--suite", "paper", "--data-root", tiny_root, "--out", tmp_path)
    assert code == 0, err
    aois = ["SYN_DOWNTOWN", "SYN_HILLSIDE", "SYN_LAYERED", "SYN_SUBURB"]  # all of the root
    assert len(rows) == len(PAPER) * 3 * len(aois) and f"{len(rows)} job(s)" in err
    assert {(r[1], r[2], r[3]) for r in rows} == {(m, a, str(s)) for m in PAPER for a in aois
                                                  for s in (0, 1, 2)}
    assert all(r[0] == "run" and r[5] == "" for r in rows)  # nothing done, no --set diff
    for aoi in aois:
        order = [r[1] for r in rows if r[2] == aoi]
        assert order == [m for m in PAPER for _ in range(3)]  # eogs, hlcgs first: the sources
        first = {m: order.index(m) for m in PAPER}
        last = {m: len(order) - 1 - order[::-1].index(m) for m in PAPER}
        for reuser, source in (("eogs-replacement", "eogs"), ("eogs-eq1", "eogs"),
                               ("hlcgs-eq1", "hlcgs")):
            assert last[source] < first[reuser]
    # the jobs are those of the same methods, seeds and preset cpu spelled out
    code, plain, _ = dry(capsys, "--methods", ",".join(PAPER), "--seeds", "0,1,2", "--preset",
                         "cpu", "--aois", "all", "--data-root", tiny_root, "--out", tmp_path)
    assert code == 0 and plain == rows


def test_suite_combines_with_other_flags(tiny_root, tmp_path, capsys):
    code, rows, err = dry(capsys, "--suite", "paper", "--seeds", "0", "--aois", "SYN_SUBURB",
                          "--data-root", tiny_root, "--out", tmp_path)
    assert code == 0, err
    assert [(r[1], r[2], r[3]) for r in rows] == [(m, "SYN_SUBURB", "0") for m in PAPER]
    cpu = {r[1]: r[4] for r in rows}
    code, tiny, _ = dry(capsys, "--suite", "paper", "--seeds", "0", "--aois", "SYN_SUBURB",
                        "--preset", "tiny", "--set", "iterations=3", "--data-root", tiny_root,
                        "--out", tmp_path)
    assert code == 0 and len(tiny) == len(PAPER)
    assert all(cpu[r[1]] != r[4] for r in tiny)  # another preset: other run folders
    assert all("iterations=3" in r[5] for r in tiny)


def test_suite_refuses_methods_and_unknown_names(tiny_root, tmp_path, capsys):
    code, _, err = dry(capsys, "--suite", "paper", "--methods", "eogs", "--data-root", tiny_root,
                       "--out", tmp_path)
    assert code == 2 and "--suite paper sets the methods (eogs, hlcgs," in err
    assert err.count("\n") == 1
    with pytest.raises(SystemExit):
        main(["run", "--suite", "nope", "--dry-run"])
    assert "invalid choice: 'nope'" in capsys.readouterr().err


def test_plain_run_keeps_its_defaults(tiny_root, tmp_path, capsys):
    code, rows, _ = dry(capsys, "--data-root", tiny_root, "--out", tmp_path)
    assert code == 0 and {r[1] for r in rows} == {"eogs", "hlcgs"} and {r[3] for r in rows} == {"0"}
    assert len(rows) == 2 * 4  # eogs and hlcgs on the four AOIs


CLAIM = ("eogs", "hlcgs", "hlcgs-no-rm", "hlcgs-no-drc", "hlcgs-no-sls", "dispersion-reg",
         "eogs-replacement", "hlcgs-replacement")


def test_claim_suite_runs_on_test_scenes_only(tmp_path, monkeypatch, capsys):
    """`--suite claim`: the test scenes (3 data seeds per built-in style from bench.scene_sets'
    TEST set, none of them a development scene), 2 training seeds, the claim's methods with each
    replacement after its source."""
    from bench.scene_sets import TEST, scene_set

    monkeypatch.setenv("HLCBENCH_CACHE", str(tmp_path / "cache"))
    assert SUITES["claim"].methods == CLAIM
    code, rows, err = dry(capsys, "--suite", "claim", "--data-preset", "tiny", "--out",
                          tmp_path / "runs")
    assert code == 0, err
    scenes = sorted({r[2] for r in rows})
    assert len(scenes) == 12 and all(scene_set(s) == "test" for s in scenes)
    assert {int(s.split("@")[1]) for s in scenes} == set(TEST[:3])
    assert len(rows) == len(CLAIM) * 2 * 12
    for scene in scenes:
        order = [r[1] for r in rows if r[2] == scene]
        for reuser, source in (("eogs-replacement", "eogs"), ("hlcgs-replacement", "hlcgs")):
            assert len(order) - 1 - order[::-1].index(source) < order.index(reuser)
