"""Method registry: built-in names and third-party methods through the entry-point group."""
import pytest

from methods import base


class _PluginMethod(base.Method):
    name = "plugin-test"
    config_class = dict

    def setup(self, scene, config, seed):
        pass

    @property
    def num_steps(self):
        return 0

    def train_step(self, step):
        return {}

    def export_dsm(self, grid):
        raise NotImplementedError

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


class _EP:
    def __init__(self, name, obj):
        self.name, self.value, self._obj = name, f"somepkg:{name}", obj

    def load(self):
        return self._obj


def test_builtin_methods_registered():
    names = base.available()
    for n in ("eogs", "eogs-fixed", "hlcgs", "hlcgs-no-rm", "hlcgs-no-drc", "hlcgs-no-sls",
              "dispersion-reg", "eogs-replacement"):
        assert n in names
    with pytest.raises(KeyError, match="unknown method 'nope'; available: .*eogs"):
        base.get("nope")


def test_entry_point_plugins(monkeypatch):
    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))
    calls = []

    def fake_entry_points(group):
        calls.append(group)
        return [_EP("plugin-test", _PluginMethod)]

    monkeypatch.setattr(base.metadata, "entry_points", fake_entry_points)
    assert base.get("plugin-test") is _PluginMethod
    assert "plugin-test" in base.available()
    assert calls[0] == base.ENTRY_POINT_GROUP == "hlcbench.methods"

    monkeypatch.setattr(base.metadata, "entry_points", lambda group: [_EP("bad", object)])
    with pytest.raises(TypeError, match="not a Method subclass"):
        base.available()
