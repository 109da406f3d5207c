"""AOI names as scenes of a style (metrics/scenes.py): STYLE@N, plain names as data seed 0,
malformed and duplicate names."""
import pytest

from metrics import EvaluationError
from metrics.scenes import group_by_style, scene_style


def test_style_and_data_seed_of_a_name():
    assert scene_style("SYN_DOWNTOWN@3") == ("SYN_DOWNTOWN", 3)
    assert scene_style("SYN_DOWNTOWN") == ("SYN_DOWNTOWN", 0)
    assert scene_style("JAX_004") == ("JAX_004", 0)
    assert scene_style("SYN_A@0") == ("SYN_A", 0)


def test_a_plain_name_joins_its_style_in_data_seed_order():
    got = group_by_style(["SYN_DOWNTOWN@10", "JAX_004", "SYN_DOWNTOWN@2", "SYN_DOWNTOWN"])
    assert got == {"JAX_004": ["JAX_004"],
                   "SYN_DOWNTOWN": ["SYN_DOWNTOWN", "SYN_DOWNTOWN@2", "SYN_DOWNTOWN@10"]}


@pytest.mark.parametrize("name", ["SYN@", "@3", "SYN@x", "SYN@-1", "SYN@03", "A@1@2", "SYN@1.5"])
def test_a_malformed_name_is_a_one_line_error(name):
    with pytest.raises(EvaluationError, match="expected STYLE or STYLE@N") as e:
        scene_style(name)
    assert "\n" not in str(e.value)


def test_two_names_of_one_scene_are_an_error():
    with pytest.raises(EvaluationError, match="'SYN_A' and 'SYN_A@0' are the same scene"):
        group_by_style(["SYN_A", "SYN_A@0"])
    with pytest.raises(EvaluationError, match="empty"):
        scene_style("")
