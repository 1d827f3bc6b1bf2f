import pytest

from mpsjax import Scheme, SchemeError
from mpsjax.scheme import CASES


def test_table1_cases():
    c4 = Scheme.from_name("MPS-HS-HL-ECS-GC-BK-AC")
    assert (c4.laplacian, c4.source, c4.gradient, c4.kernel, c4.anticlustering) == \
        ("hl", "ecs", "gc", "BK", True)
    c3 = Scheme.from_name("MPS-IL-GM-BK")
    assert (c3.laplacian, c3.source, c3.gradient, c3.kernel, c3.anticlustering) == \
        ("il", "standard", "gm", "BK", False)
    for n, name in CASES.items():
        assert Scheme.case(n).name == name
        assert Scheme.from_name(name).name == name


def test_any_order_and_defaults():
    assert Scheme.from_name("mps-ac-bk-gc-hs-hl") == Scheme("hl", "hs", "gc", "BK", True)
    assert Scheme.from_name("MPS") == Scheme()


@pytest.mark.parametrize("name,needle", [
    ("MPS-HL-IL", "contradictory"), ("MPS-GC-GM", "contradictory"), ("MPS-OK-BK", "contradictory"),
    ("MPS-XX", "unknown part 'XX'"), ("HS-HL", "must start"), ("MPS-ECS", "without HS"),
    ("MPS-HS-HS", "repeats"), ("", "expected a name"), ("case9", "case 9"),
])
def test_bad_names(name, needle):
    with pytest.raises(SchemeError, match=needle):
        Scheme.from_name(name)
