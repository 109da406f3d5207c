"""Method registry: built-in names and third-party methods through the entry-point group."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from methods import base, registry

ROOT = Path(__file__).resolve().parents[1]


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
    names = registry.available()
    for n in ("eogs", "hlcgs", "hlcgs-no-rm", "hlcgs-no-drc", "hlcgs-no-sls",
              "dispersion-reg", "eogs-replacement", "eogs-eq1", "hlcgs-eq1", "hlcgs-replacement"):
        assert n in names
        assert registry.get(n).name == n
    with pytest.raises(KeyError, match="unknown method 'nope'; available: .*eogs"):
        registry.get("nope")


def test_entry_point_plugins(monkeypatch):
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    calls = []

    def fake_entry_points(group):
        calls.append(group)
        return [_EP("plugin-test", _PluginMethod)]

    monkeypatch.setattr(registry.metadata, "entry_points", fake_entry_points)
    assert registry.get("plugin-test") is _PluginMethod
    assert "plugin-test" in registry.available()
    assert calls[0] == registry.ENTRY_POINT_GROUP == "hlcbench.methods"

    # entry points load on use, like the built-in specs: listing names does not import them
    monkeypatch.setattr(registry.metadata, "entry_points", lambda group: [_EP("bad", object)])
    assert "bad" in registry.available()
    with pytest.raises(TypeError, match="not a Method subclass"):
        registry.get("bad")


def test_builtins_are_specs_registered_classes_do_not_shadow_them(monkeypatch):
    monkeypatch.setattr(registry, "_REGISTRY", {})
    assert registry.get("eogs").__module__ == "methods.eogs.method"

    class Impostor(_PluginMethod):
        name = "eogs"

    with pytest.raises(ValueError, match="'eogs' registered twice"):
        registry.register(Impostor)
    with pytest.raises(TypeError, match="not a Method subclass"):
        registry.register(object)


LIGHT = ("import contextlib, io, json, runpy, sys\n"
         "from methods.registry import available\n"
         "names = available()\n"
         "helps = []\n"
         "for argv in (['--help'], ['run', '--help'], ['check', '--help']):\n"
         "    sys.argv = ['bench', *argv]\n"
         "    with contextlib.redirect_stdout(io.StringIO()) as out:\n"
         "        try:\n"
         "            runpy.run_module('bench', run_name='__main__', alter_sys=True)\n"
         "        except SystemExit:\n"
         "            pass\n"
         "    helps.append(out.getvalue())\n"
         "print(json.dumps({'names': names, 'helps': helps, 'modules': sorted(sys.modules)}))\n")


def test_cli_help_and_method_listing_import_no_torch_and_no_method():
    r = subprocess.run([sys.executable, "-c", LIGHT], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {"eogs", "hlcgs", "eogs-replacement"} <= set(out["names"])
    assert all("usage: python -m bench" in h for h in out["helps"])
    assert "--methods" in out["helps"][1] and "--thresholds" in out["helps"][2]
    mods = out["modules"]
    assert [m for m in mods if m.split(".")[0] == "torch"] == []
    # the contract and its leaf types (and the machine leaf, for the OpenMP wait policy), no
    # method package
    assert [m for m in mods if m.startswith("methods.")] == [
        "methods.base", "methods.builtin", "methods.machine", "methods.registry", "methods.scene",
        "methods.specs"]
