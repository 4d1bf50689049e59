"""Round trip: ``load(save(d))`` prints the same summary and simulates to the same numbers, bit for bit."""

import numpy as np
import pytest
from file_cases import BLOCKS, examples, one_block

import blocks
from blockflow import Diagram, load, save, simulate

pytest.importorskip("yaml")


def same_run(a: Diagram, b: Diagram, tspan, **options):
    if any(block.n_noise for block in _leaves(a)):      # an SDE: its own default tolerances, and a seed
        options = {k: v for k, v in options.items() if k not in ("rtol", "atol")}
        options.setdefault("seed", 7)
    ra, rb = simulate(a, tspan, **options), simulate(b, tspan, **options)
    assert ra.status == rb.status
    assert ra.t.shape == rb.t.shape and np.array_equal(ra.t, rb.t)
    assert ra.x.shape == rb.x.shape and np.array_equal(ra.x, rb.x, equal_nan=True)
    assert ra.nfev == rb.nfev
    sa, sb = ra.signals(), rb.signals()             # every output, recomputed by each side's blocks
    assert sa.keys() == sb.keys()
    assert all(np.array_equal(sa[k], sb[k], equal_nan=True) for k in sa)
    return ra


def _leaves(d: Diagram):
    for node in d.blocks.values():
        yield from (_leaves(node) if isinstance(node, Diagram) else [node])


def round_trip(d: Diagram, path) -> Diagram:
    save(d, path)
    back = load(path)
    assert str(back) == str(d)
    assert back.to_dict() == d.to_dict()
    return back


def test_every_library_block_has_a_case():
    assert {name.split("/")[0] for name in BLOCKS} == set(blocks.__all__)


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
@pytest.mark.parametrize("name", sorted(BLOCKS))
def test_library_block(name, suffix, tmp_path):
    d = one_block(BLOCKS[name]())
    back = round_trip(d, tmp_path / f"block{suffix}")
    assert type(back.blocks["b"]) is type(d.blocks["b"])
    same_run(d, back, (0, 2), rtol=1e-8, atol=1e-10, t_eval=np.linspace(0, 2, 201))


EXAMPLES = examples()


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_diagram(name, suffix, tmp_path):
    make, options = EXAMPLES[name]
    options = dict(options)
    tspan = options.pop("tspan")
    d = make()
    back = round_trip(d, tmp_path / f"example{suffix}")
    res = same_run(d, back, tspan, **options)
    if name == "MRAC S4":
        assert res.status == "diverged"          # the burst, on both sides of the file


def test_the_floats_keep_their_bits(tmp_path):
    values = [0.1, 1 / 3, np.nextafter(1.0, 2.0), 5e-324, 1.7976931348623157e308, -0.0, 2.0**-1074 * 3]
    d = Diagram()
    d.add("c", blocks.Constant(values))
    back = round_trip(d, tmp_path / "floats.json")
    got = back.blocks["c"].param_values()["value"]
    assert got.tobytes() == np.asarray(values, dtype=float).tobytes()
