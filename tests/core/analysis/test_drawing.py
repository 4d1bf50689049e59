"""Pictures of a diagram: DOT text, the matplotlib drawing, and print(d)."""

import re
import shutil
import subprocess

import matplotlib.pyplot as plt
import pytest
from matplotlib.patches import FancyArrowPatch
from toy_blocks import Add, Const, Lag, Scale

from blockflow import BlockflowError, Diagram, ParameterError, compile
from examples import mrac


def leaf_wires(d):
    """Every wire between leaf ports, from the compiled system (an independent flattening)."""
    system = compile(d)
    return {(f"{s}.{sp}", f"{dst}.{dp}") for (dst, dp), (s, sp) in system.wires.items()}


def small():
    d = Diagram()
    d.add("src", Const(1.0))
    d.add("sum", Add())
    d.add("lag", Lag(tau=0.5, width=1))
    d.add("gain", Scale(-2.0))
    for src, dst in [("src.y", "sum.u0"), ("sum.y", "lag.u"), ("lag.y", "gain.u"), ("gain.y", "sum.u1")]:
        d.connect(src, dst)
    return d


def edges_of(dot):
    return re.findall(r'^\s*("[^"]+"(?::"\w+":[ew])?) -> ("[^"]+"(?::"\w+":[ew])?)', dot, flags=re.M)


def test_dot_has_every_block_and_wire():
    d = mrac.rohrs_diagram()
    dot = d.to_dot(title="MRAC")
    assert dot.startswith("digraph blockflow {") and dot.rstrip().endswith("}")
    for path in ["r", "n", "reference_model", *[f"feedback_loop.{b}" for b in d.blocks["feedback_loop"].blocks]]:
        assert re.search(rf'^\s*"{re.escape(path)}" \[label=', dot, flags=re.M), path
    assert 'subgraph "cluster_feedback_loop"' in dot and 'label="feedback_loop (subsystem)"' in dot
    edges = set(edges_of(dot))
    assert len(edges_of(dot)) == 4 + 10 + 4 + 2          # top wires, inner wires, exposed inputs / outputs
    for src, dst in d.blocks["feedback_loop"].wires:
        (sb, sp), (db, dp) = src.split("."), dst.split(".")
        assert (f'"feedback_loop.{sb}":"{sp}":e', f'"feedback_loop.{db}":"{dp}":w') in edges
    assert ('"r":"y":e', '"feedback_loop@r"') in edges                          # into the subsystem port
    assert ('"feedback_loop@r"', '"feedback_loop.regressor":"u0":w') in edges    # and on to its targets
    assert ('"feedback_loop.plant_model":"y":e', '"feedback_loop@yp"') in edges
    assert 'label="parameter_estimates.theta [2]"' in dot      # wire labels carry the signal and its width
    assert "w [2]" in dot and "2 states" in dot and 'label="MRAC"' in dot


def test_dot_escapes_record_characters():
    d = Diagram()
    d.add("f", mrac.Source(lambda t: 1.0))          # describe() is 'func=<lambda>'
    dot = d.to_dot()
    assert "func=\\<lambda\\>" in dot


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz 'dot' is not installed")
def test_dot_renders_with_graphviz():
    out = subprocess.run(["dot", "-Tsvg"], input=mrac.rohrs_diagram().to_dot(), capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "<svg" in out.stdout and "Warning" not in out.stderr


def test_draw_has_every_block_and_labelled_wire():
    d = mrac.rohrs_diagram()
    fig = d.draw()
    ax = fig.axes[0]
    texts = [t.get_text() for t in ax.texts]
    for path in ["r", "n", "reference_model", *d.blocks["feedback_loop"].blocks]:
        assert any(t.split("\n")[0] == path for t in texts), path
    assert "feedback_loop" in texts                                   # the subsystem frame
    wires = leaf_wires(d)
    arrows = [p for p in ax.patches if isinstance(p, FancyArrowPatch)]
    assert len(arrows) == len(wires) == 15
    for src, _ in wires:                                              # one label per signal
        block, port = src.rsplit(".", 1)
        label = f"{block.rsplit('.', 1)[-1]}.{port}"
        assert any(t == label or t.startswith(label + " [") for t in texts), label
    assert ax.get_title() == "Diagram: 11 blocks, 15 wires"
    plt.close(fig)


def test_draw_into_given_axes_and_incomplete_diagrams():
    d = small()
    d.add("dangling", Scale(1.0))                     # an unwired input: drawing still works
    fig, ax = plt.subplots()
    assert d.draw(ax, title="loop") is fig and ax.get_title() == "loop"
    assert sum(isinstance(p, FancyArrowPatch) for p in ax.patches) == 4
    plt.close(fig)
    loop = Diagram()
    loop.add("a", Scale(1.0))
    loop.add("b", Scale(2.0))
    loop.connect("a.y", "b.u")
    loop.connect("b.y", "a.u")                        # an algebraic loop: drawing still works
    loop.expose_output("out", "b.y")
    fig = loop.draw(show_types=False)
    assert {"a", "b", "out"} <= {t.get_text() for t in fig.axes[0].texts}
    plt.close(fig)


def test_draw_exposed_ports_of_the_diagram():
    d = Diagram()
    d.add("lag", Lag())
    d.expose_input("u", "lag.u")
    d.expose_output("y", "lag.y")
    fig = d.draw()
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert "u" in texts and "y" in texts
    assert sum(isinstance(p, FancyArrowPatch) for p in fig.axes[0].patches) == 2
    plt.close(fig)
    dot = d.to_dot()
    assert '"@u" -> "lag":"u":w' in dot and '"lag":"y":e -> "@y"' in dot


def test_print_gives_a_readable_summary():
    text = str(mrac.rohrs_diagram())
    assert text.splitlines()[0] == "Diagram with 4 blocks, 4 wires, 5 states:"
    assert "feedback_loop: subsystem(r[1], ym[1], n[1] -> yp[1], y_hat[1]; 8 blocks, 4 states)" in text
    assert "GradientAdapter(" in text and "e[1], w[2] -> theta[2]; states theta[2]" in text
    assert "parameter_estimates.theta -> control.u0  [2]" in text
    assert "r.y -> feedback_loop.r" in text and "input r -> regressor.u0, adaptation_regressor.u0" in text
    assert "output yp <- plant_model.y" in text


def test_bad_arguments():
    with pytest.raises(ParameterError, match="rankdir"):
        small().to_dot(rankdir="XY")
    from blockflow.drawing import draw, to_dot

    with pytest.raises(BlockflowError, match="expected a Diagram"):
        to_dot(Lag())
    with pytest.raises(BlockflowError, match="expected a Diagram"):
        draw(Lag())
