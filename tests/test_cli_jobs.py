"""Job expansion: --set overrides into nested configs, sweeps, value parsing, hashing."""
import dataclasses

import pytest

import test_cli_fakemethod  # noqa: F401  (registers the fake methods)
from bench.coercion import coerce, split_values
from bench.config_paths import config_diff, resolve_key, with_value
from bench.errors import JobError
from bench.hashing import config_hash, to_plain
from bench.jobs import expand_jobs, method_configs, parse_seeds
from test_cli_fakemethod import FakeConfig


def test_resolve_key_full_path_tail_and_ambiguity():
    cfg = FakeConfig()
    assert resolve_key(cfg, "hlc.tau_c") == "hlc.tau_c"
    assert resolve_key(cfg, "tau_c") == "hlc.tau_c"
    assert resolve_key(cfg, "iterations") == "schedule.iterations"
    assert resolve_key(cfg, "nope") is None

    @dataclasses.dataclass
    class A:
        x: int = 1

    @dataclasses.dataclass
    class Two:
        a: A = dataclasses.field(default_factory=A)
        b: A = dataclasses.field(default_factory=A)

    with pytest.raises(JobError, match="ambiguous, matches a.x, b.x"):
        resolve_key(Two(), "x")


def test_coerce_by_type_hint():
    assert coerce("3", int) == 3 and coerce("1e3", int) == 1000
    assert coerce("0.35", float) == 0.35
    assert coerce("true", bool) is True and coerce("0", bool) is False
    assert coerce("none", float | None) is None and coerce("2.5", float | None) == 2.5
    assert coerce("(0.2, 0.6)", tuple[float, float]) == (0.2, 0.6)
    for raw, hint in (("abc", float), ("1.5", int), ("maybe", bool), ("(1,2,3)", tuple[float, float])):
        with pytest.raises(ValueError):
            coerce(raw, hint)


def test_split_values_keeps_brackets():
    assert split_values("0.35, 0.40,0.45") == ["0.35", "0.40", "0.45"]
    assert split_values("(0.2,0.6),(0.1,0.5)") == ["(0.2,0.6)", "(0.1,0.5)"]


def test_with_value_replaces_nested_and_validates():
    cfg = FakeConfig()
    new = with_value(cfg, "hlc.tau_c", 0.3)
    assert new.hlc.tau_c == 0.3 and cfg.hlc.tau_c == 0.45  # original untouched
    with pytest.raises(ValueError, match="tau_c"):
        with_value(cfg, "hlc.tau_c", 1.5)  # FakeHLC.__post_init__ runs again


def test_sweep_expands_one_config_per_value_with_prefix_and_global_keys():
    cfgs = method_configs(["test-plane", "test-noisy"], "cpu",
                          ["test-plane.tau_c=0.35,0.40,0.45", "iterations=2"])
    plane = [(c, d) for m, c, d in cfgs if m == "test-plane"]
    noisy = [(c, d) for m, c, d in cfgs if m == "test-noisy"]
    assert [c.hlc.tau_c for c, _ in plane] == [0.35, 0.40, 0.45]
    assert all(c.schedule.iterations == 2 for c, _ in plane + noisy)
    assert len(noisy) == 1 and noisy[0][0].hlc.tau_c == 0.45
    # the diff lists only fields that differ from the preset's default (0.45 is the default)
    assert [d for _, d in plane] == [{"hlc.tau_c": 0.35, "schedule.iterations": 2},
                                     {"hlc.tau_c": 0.40, "schedule.iterations": 2},
                                     {"schedule.iterations": 2}]


def test_two_swept_keys_make_the_cartesian_product():
    cfgs = method_configs(["test-plane"], "cpu", ["tau_c=0.3,0.4", "eta_max=0.01,0.02,0.03"])
    assert len(cfgs) == 6
    assert {(c.hlc.tau_c, c.hlc.eta_max) for _, c, _ in cfgs} == {
        (t, e) for t in (0.3, 0.4) for e in (0.01, 0.02, 0.03)}


@pytest.mark.parametrize("sets, message", [
    (["nope=1"], "no selected method .* has a config field 'nope'"),
    (["test-plane.tau=1"], "test-plane's config has no field 'tau'; did you mean tau_c"),
    (["tau_c=abc"], "bad value 'abc' for test-plane hlc.tau_c"),
    (["tau_c=1.5"], "bad value '1.5' .*tau_c must be in"),
    (["test-noisy.tau_c=0.3"], "method test-noisy is not among --methods"),
    (["tau_c"], "expected key=value"),
    (["tau_c=0.3,"], "empty value"),
])
def test_bad_set_is_a_one_line_error(sets, message):
    with pytest.raises(JobError, match=message) as exc:
        method_configs(["test-plane"], "cpu", sets)
    assert "\n" not in str(exc.value)


def test_unknown_preset_is_an_error():
    with pytest.raises(JobError, match="preset 'huge'"):
        method_configs(["test-plane"], "huge", [])


def test_config_hash_ignores_device_but_not_values():
    a = to_plain(FakeConfig())
    b = to_plain(dataclasses.replace(FakeConfig(), device="cuda"))
    c = to_plain(with_value(FakeConfig(), "hlc.tau_c", 0.3))
    assert config_hash(a) == config_hash(b) != config_hash(c)
    assert len(config_hash(a)) == 64
    assert config_diff(FakeConfig(), FakeConfig()) == {}


def test_a_field_added_later_keeps_the_earlier_hashes_at_its_default(tiny_root):
    """hlc.q_foot (like optim.frame_scale_m and schedule.opacity_reset_every) came after records
    existed: at its default ("mean") the config hashes as it did without the fields (what an
    earlier record's config is); "sum" is another config."""
    from methods.config_tree import hash_neutral_defaults
    from methods.registry import get

    jobs = expand_jobs(["hlcgs"], ["SYN_SUBURB"], [0], "tiny", ["q_foot=mean,sum"], tiny_root)
    by = {j.config_dict["hlc"]["q_foot"]: j for j in jobs}
    assert set(by) == {"mean", "sum"} and by["sum"].diff == {"hlc.q_foot": "sum"}
    earlier = {k: dict(v) if isinstance(v, dict) else v for k, v in by["mean"].config_dict.items()}
    for path, default in hash_neutral_defaults(get("hlcgs").default_config("tiny")).items():
        section, name = path.split(".")
        if earlier[section][name] == default:  # an earlier record had no such field
            del earlier[section][name]
    assert by["mean"].config_hash == config_hash(earlier)
    assert by["sum"].config_hash != by["mean"].config_hash
    cfg = get("hlcgs").default_config("tiny")
    assert hash_neutral_defaults(cfg) == {"hlc.q_foot": "mean", "optim.frame_scale_m": 0.0,
                                          "schedule.opacity_reset_every": 0,
                                          # the stereo start (docs/stereo.md)
                                          "init.stereo": "", "init.stereo_fog": 0.1,
                                          "init.stereo_opacity": 0.5,
                                          "init.stereo_scale_cells": 0.5,
                                          "init.stereo_flatness": 0.1,
                                          "init.stereo_stride": 1}
    # only the default is left out, and only where it is: nothing else changes the hash
    plain = to_plain(cfg)
    assert config_hash(plain, {"hlc.q_foot": "sum"}) == config_hash(plain)
    assert config_hash(plain, {"hlc.nope": 1, "nope.x": 2}) == config_hash(plain)
    assert config_hash(plain, hash_neutral_defaults(cfg)) == config_hash(earlier)
    # an earlier hlcgs run computed "mean": its checkpoint serves "mean" only
    rep = get("hlcgs-replacement")
    assert rep.accepts_checkpoint(earlier, cfg)
    assert not rep.accepts_checkpoint(earlier, dataclasses.replace(
        cfg, hlc=dataclasses.replace(cfg.hlc, q_foot="sum")))


def test_expand_jobs_keys_and_input_fingerprint(tiny_root, tmp_path):
    jobs = expand_jobs(["test-plane", "test-noisy"], ["SYN_SUBURB", "SYN_HILLSIDE"], [0, 1],
                       "tiny", ["tau_c=0.3,0.45"], tiny_root)
    assert len(jobs) == 2 * 2 * 2 * 2
    assert len({(j.method, j.aoi, j.seed, j.config_hash) for j in jobs}) == len(jobs)
    assert [j.aoi for j in jobs[:8]] == ["SYN_SUBURB"] * 8  # AOI by AOI
    suburb = [j for j in jobs if j.aoi == "SYN_SUBURB" and j.method == "test-plane"]
    assert any(k.startswith("images/SYN_SUBURB/") for k in suburb[0].inputs)
    assert any(k.startswith("truth/SYN_SUBURB/") for k in suburb[0].inputs)
    # the same AOI name with other input bytes gets another run hash, same config hash
    import shutil
    other = tmp_path / "data"
    for sub in ("images", "rpcs", "truth"):
        shutil.copytree(tiny_root / sub / "SYN_SUBURB", other / sub / "SYN_SUBURB")
    txt = other / "rpcs" / "SYN_SUBURB" / "test.txt"
    txt.write_text(txt.read_text() + "\n")
    j2 = expand_jobs(["test-plane"], ["SYN_SUBURB"], [0], "tiny", [], other)[0]
    j1 = next(j for j in suburb if j.seed == 0 and not j.diff)
    assert j1.config_hash == j2.config_hash and j1.run_hash != j2.run_hash


def test_checkpoint_source_jobs_come_first(tiny_root):
    jobs = expand_jobs(["test-reuse", "test-noisy", "test-plane"], ["SYN_SUBURB"], [0], "cpu",
                       [], tiny_root)
    assert [j.method for j in jobs] == ["test-plane", "test-reuse", "test-noisy"]


def test_parse_seeds():
    assert parse_seeds("0,1,2") == [0, 1, 2]
    assert parse_seeds("3,3") == [3]
    for bad in ("a", "", "-1"):
        with pytest.raises(JobError):
            parse_seeds(bad)
