"""Notebooks: the SVG of a diagram, the HTML of a result, a block and a system, progress in a
Jupyter kernel, and examples/notebooks/mrac.ipynb executed headless with nbclient."""

from __future__ import annotations

import json
import os
import sys
import types
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import matplotlib.pyplot as plt
import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient
from toy_blocks import Add, Const, Lag, Scale

from blockflow import Block, BlockflowError, Diagram, SimulationResult, compile, grid, simulate
from blockflow.analysis.svg import to_svg
from blockflow.model.diagram import SVG_MAX_BLOCKS
from blockflow.results import progress
from blockflow.results.notebook import block_html, result_html, system_html
from blocks import Relay, Sensor, UnitDelay
from examples import mrac

ROOT = Path(__file__).parents[3]
NOTEBOOK = ROOT / "examples" / "notebooks" / "mrac.ipynb"
SVG = "{http://www.w3.org/2000/svg}"


def svg_texts(svg: str) -> list[str]:
    root = ET.fromstring(svg)              # the SVG is well-formed XML
    assert root.tag == f"{SVG}svg"
    return [el.text or "" for el in root.iter(f"{SVG}text")]


def html_rows(html_text: str) -> dict[str, list[str]]:
    """The body rows of every table in our HTML, by their first cell. The HTML is parsed as XML, which
    also checks that every tag is closed and every user text escaped."""
    root = ET.fromstring(html_text)
    rows = {}
    for tr in root.iter("tr"):
        cells = ["".join(cell.itertext()) for cell in tr if cell.tag in ("td", "th")]
        rows.setdefault(cells[0], cells[1:])
    return rows


def loop(gain: float = -2.0) -> Diagram:
    """src -> sum -> lag -> gain -> sum: stable for gain < 1, diverging (x' = (gain - 1) x / tau) above."""
    d = Diagram()
    d.add("src", Const(1.0))
    d.add("sum", Add())
    d.add("lag", Lag(tau=0.5))
    d.add("gain", Scale(gain))
    for src, dst in [("src.y", "sum.u0"), ("sum.y", "lag.u"), ("lag.y", "gain.u"), ("gain.y", "sum.u1")]:
        d.connect(src, dst)
    return d


def chain(n: int) -> Diagram:
    d = Diagram()
    d.add("src", Const(1.0))
    for i in range(n - 1):
        d.add(f"lag{i}", Lag())
        d.connect("src.y" if i == 0 else f"lag{i - 1}.y", f"lag{i}.u")
    return d


class Odd(Lag):
    """A block whose description is markup."""

    def describe(self) -> str:
        return "<b>'x'</b> & y < 1"


# -- the diagram as SVG ---------------------------------------------------------------------------------
def test_svg_parses_and_names_every_block():
    d = mrac.rohrs_diagram()
    texts = svg_texts(d._repr_svg_())
    leaves = ["r", "n", "reference_model", *d.blocks["feedback_loop"].blocks]
    assert set(leaves) <= set(texts)
    assert "feedback_loop" in texts                      # the subsystem's frame
    assert "Diagram: 11 blocks, 15 wires" in texts       # the title of draw()
    assert "TransferFunction" in texts                   # the types are shown


def test_svg_leaves_no_pyplot_figure_open():
    d = mrac.rohrs_diagram()
    before = plt.get_fignums()
    assert d._repr_svg_()
    assert plt.get_fignums() == before
    fig = d.draw()                                       # draw() itself does register its figure
    assert plt.get_fignums() == [*before, fig.number]
    plt.close(fig)


def test_svg_escapes_markup_in_descriptions():
    d = Diagram()
    d.add("odd", Odd())
    d.add("src", Const(1.0))
    d.connect("src.y", "odd.u")
    svg = d._repr_svg_()
    assert "<b>" not in svg
    assert "<b>'x'</b> & y < 1" in "\n".join(svg_texts(svg))           # the text, read back


def test_svg_is_the_same_text_each_time():
    assert loop()._repr_svg_() == loop()._repr_svg_()


def test_to_svg_takes_draws_options_and_refuses_what_is_no_diagram():
    texts = svg_texts(to_svg(loop(), title="a loop", show_types=False))
    assert "a loop" in texts and "lag" in texts and "Lag" not in texts
    with pytest.raises(BlockflowError, match="to_svg: expected a Diagram, got Lag"):
        to_svg(Lag())


def test_a_big_diagram_shows_its_repr_instead():
    inner = chain(SVG_MAX_BLOCKS // 2 + 1)
    inner.expose_output("y", f"lag{SVG_MAX_BLOCKS // 2 - 1}.y")
    big = chain(SVG_MAX_BLOCKS // 2)
    big.add("inner", inner)                              # leaves inside subsystems count
    assert len(big.blocks) <= SVG_MAX_BLOCKS < 2 * (SVG_MAX_BLOCKS // 2) + 1
    assert big._repr_svg_() is None
    assert chain(SVG_MAX_BLOCKS)._repr_svg_() is not None


# -- the result as HTML ---------------------------------------------------------------------------------
def test_result_html_shows_status_facts_and_final_values():
    res = simulate(loop(), (0, 3))
    html = res._repr_html_()
    assert "SimulationResult" in html and ">success<" in html
    rows = html_rows(html)
    assert rows["method"] == ["RK45"]
    assert rows["span"] == ["t = 0 ... 3"]
    assert rows["samples"] == [str(res.t.size)]
    assert rows["evaluations (nfev)"] == [str(res.nfev)]
    assert "message" not in rows                         # said only when the run did not finish
    assert rows["lag.x[0]"] == ["state", f"{res.x[0, -1]:.6g}"]
    for name in ("src.y", "sum.y", "lag.y", "gain.y"):   # computed from the last sample alone
        assert rows[name] == ["signal", f"{res.signal(name)[0, -1]:.6g}"], name


def test_result_html_of_a_diverged_run_says_why():
    res = simulate(loop(gain=3.0), (0, 100))
    assert res.status == "diverged"
    rows = html_rows(res._repr_html_())
    assert ">diverged<" in res._repr_html_()
    assert rows["message"] == [res.message] and "diverged at t" in res.message
    assert rows["span"] == [f"t = 0 ... {res.t_stop:g}"]


def test_result_html_of_a_batch_shows_mean_and_std():
    taus = [0.5, 1.0, 2.0]
    res = simulate(loop(), (0, 1), params={"lag.tau": taus})
    html = res._repr_html_()
    assert "mean ± std over the 3 columns" in html
    rows = html_rows(html)
    assert rows["batch shape"] == ["3 (variant)"]
    final = res.x[0, -1]
    assert rows["lag.x[0]"] == ["state", f"{np.mean(final):.6g} ± {np.std(final, ddof=1):.3g}"]
    gain = res.signal("gain.y")[0, -1]
    assert rows["gain.y"] == ["signal", f"{np.mean(gain):.6g} ± {np.std(gain, ddof=1):.3g}"]


def test_result_html_of_a_grid_names_its_axes_and_counts_diverged_columns():
    res = simulate(loop(), (0, 5), params=grid({"gain.k": [-2.0, 3.0], "lag.tau": [0.5, 1.0, 2.0]}))
    rows = html_rows(res._repr_html_())
    assert rows["batch shape"] == ["2 x 3 (gain.k x lag.tau)"]
    assert rows["diverged columns"] == [f"{np.count_nonzero(np.isfinite(res.diverged_at))} of 6"]
    final = res.x[0, -1].ravel()
    ok = final[np.isfinite(final)]
    assert 0 < ok.size < 6                                          # gain 3 diverges: those columns read NaN
    assert rows["lag.x[0]"] == ["state", f"{np.mean(ok):.6g} ± {np.std(ok, ddof=1):.3g} "
                                         f"({6 - ok.size} of 6 NaN)"]


def test_result_html_of_an_ensemble_names_paths_and_seed():
    d = mrac.mrac_diagram(sigma=0.2)
    res = simulate(d, (0, 0.5), method="EM", dt=1e-2, n_paths=4, seed=3)
    rows = html_rows(res._repr_html_())
    assert rows["batch shape"] == ["4 (path)"] and rows["paths"] == ["4"] and rows["seed"] == ["3"]
    assert rows["steps"] == [str(res.n_steps)]
    theta = res.state("feedback_loop.parameter_estimates.theta[0]")[0, -1]
    assert rows["feedback_loop.parameter_estimates.theta[0]"] == [
        "state", f"{np.mean(theta):.6g} ± {np.std(theta, ddof=1):.3g}"]


def test_result_html_cuts_a_long_table_and_says_so():
    res = simulate(loop(), (0, 1))
    html = result_html(res, max_rows=3)
    body = [tr for tr in ET.fromstring(html).iter("tr") if tr.find("td") is not None and len(tr) == 3]
    assert len(body) == 3
    assert "2 more rows not shown" in html and "to_dict()" in html     # 1 state and 4 signals, 3 shown


def test_result_html_escapes_messages():
    system = compile(loop())
    res = SimulationResult([0.0, 1.0], np.zeros((1, 2)), system, "failed", "bad <input> & 'more'")
    html = res._repr_html_()
    assert "<input>" not in html and "&lt;input&gt; &amp; &#x27;more&#x27;" in html
    assert html_rows(html)["message"] == ["bad <input> & 'more'"]
    assert ">failed<" in html


def test_result_html_of_a_result_without_samples():
    res = SimulationResult([], np.zeros((1, 0)), compile(loop()), "failed", "no step was taken")
    html = res._repr_html_()
    rows = html_rows(html)
    assert rows["span"] == ["t = - ... -"] and rows["samples"] == ["0"]
    assert "no samples were recorded" in html and "lag.x[0]" not in rows


def test_result_html_of_a_kept_result_reads_the_kept_signals():
    res = simulate(loop(), (0, 2), keep=["lag", "gain.y"])
    rows = html_rows(res._repr_html_())
    assert rows["kept"] == [f"{len(res.kept.states)} states, {len(res.kept.signals)} signals"]
    assert rows["gain.y"] == ["signal", f"{res.signal('gain.y')[0, -1]:.6g}"]
    assert "src.y" not in rows


# -- blocks and systems ----------------------------------------------------------------------------------
def test_block_html_shows_ports_states_parameters():
    sensor = Sensor(0.005, noise=0.2)
    html = sensor._repr_html_()
    assert html.startswith('<div class="blockflow-repr">') and "<b>Sensor</b>" in html
    rows = html_rows(html)
    assert rows["input"] == ["u", "1", ""]
    assert rows["output"] == ["y", "1", "- (none)"]                 # no direct feedthrough
    assert rows["x"] == ["1", "0", "continuous", "yes"]             # size, initial, kind, noise
    assert rows["tau"] == ["0.005", "> 0"]


def test_block_html_shows_sample_time_and_events():
    rows = html_rows(UnitDelay(0.25, offset=0.05)._repr_html_())
    assert rows["period"] == ["0.25"] and rows["offset"] == ["0.05"]
    relay = Relay(0.5, -0.5)
    rows = html_rows(relay._repr_html_())
    assert rows["on"] == ["rising", ""] and rows["off"] == ["falling", ""]


def test_block_html_escapes_odd_names_and_descriptions():
    weird = type("Weird<T>", (Odd,), {})()
    html = block_html(weird)
    assert "<b>'x'" not in html and "Weird&lt;T&gt;" in html
    assert "&lt;b&gt;&#x27;x&#x27;&lt;/b&gt; &amp; y &lt; 1" in html
    html_rows(html)                                                 # well-formed


def test_block_html_of_a_block_that_skipped_init():
    class Broken(Block):
        def __init__(self):
            pass

    assert "not initialised" in Broken()._repr_html_()


def test_system_html_shows_states_inputs_outputs_backend_plan():
    system = compile(mrac.rohrs_diagram())
    html = system._repr_html_()
    rows = html_rows(html)
    assert rows["blocks"] == ["11"] and rows["states"] == ["5"] and rows["signals"] == ["11"]
    assert rows["backend"] == ["auto"]
    assert rows["evaluation plan"] == [f"{len(system.plan.output_steps)} output steps, "
                                       f"{len(system.plan.deriv_steps)} derivative steps"]
    assert rows["r"] == ["Constant", "value=2"] and rows["n"][0] == "Source"      # the inputs
    assert rows["feedback_loop.yp"] == ["feedback_loop.plant_model.y"]            # an exposed output
    assert rows["feedback_loop.parameter_estimates.theta"] == ["2"]              # a signal and its width
    for label in system.state_labels:
        assert rows[label] == ["0"]
    assert rows["feedback_loop.parameter_estimates.gamma"] == ["3.35"]


def test_system_html_names_the_backend_a_run_chose_and_the_hybrid_structure():
    d = Diagram()
    d.add("src", Const(1.0))
    d.add("hold", UnitDelay(0.5))
    d.connect("src.y", "hold.u")
    system = compile(d)
    system.rhs(0.0, system.x0)                                      # a call chooses a backend
    rows = html_rows(system._repr_html_())
    assert rows["backend"][0].startswith("auto (chosen: ")
    assert rows["sample times"] == ["0.5"]


def test_system_html_escapes_descriptions_and_cuts_long_tables():
    class OddSource(Const):
        def describe(self) -> str:
            return Odd.describe(self)

    d = Diagram()
    d.add("odd", Lag())
    d.add("src", OddSource(1.0))
    d.connect("src.y", "odd.u")
    html = system_html(compile(d), max_rows=1)
    assert "<b>'x'" not in html and "&lt;b&gt;&#x27;x&#x27;&lt;/b&gt; &amp; y &lt; 1" in html   # the source's
    assert html.count("1 more row not shown") == 2                  # signals and parameters: two each
    html_rows(html)


# -- progress in a notebook -----------------------------------------------------------------------------
class RecordingTqdm:
    """Stands in for tqdm.auto.tqdm: keeps what blockflow asked of it."""

    made: list[RecordingTqdm] = []

    def __init__(self, total, desc, **options):
        self.total, self.desc, self.options, self.n, self.closed, self.postfix = total, desc, options, 0, False, ""
        RecordingTqdm.made.append(self)

    def update(self, n):
        self.n += n

    def set_postfix_str(self, text, refresh=True):
        self.postfix = text

    def refresh(self):
        pass

    def close(self):
        self.closed = True


def fake_ipython(config) -> types.ModuleType:
    shell = None if config is None else types.SimpleNamespace(config=config)
    module = types.ModuleType("IPython")
    module.get_ipython = lambda: shell
    return module


@pytest.fixture
def kernel(monkeypatch):
    """A simulated Jupyter kernel (IPython run by IPKernelApp) with a recording tqdm.auto."""
    monkeypatch.setitem(sys.modules, "IPython", fake_ipython({"IPKernelApp": {}}))
    fake_tqdm = types.ModuleType("tqdm.auto")
    fake_tqdm.tqdm = RecordingTqdm
    monkeypatch.setitem(sys.modules, "tqdm.auto", fake_tqdm)
    RecordingTqdm.made = []
    return RecordingTqdm.made


def test_in_notebook_only_inside_a_kernel(monkeypatch):
    monkeypatch.setitem(sys.modules, "IPython", fake_ipython({"IPKernelApp": {}}))
    assert progress.in_notebook()
    monkeypatch.setitem(sys.modules, "IPython", fake_ipython({"TerminalIPythonApp": {}}))   # IPython in a terminal
    assert not progress.in_notebook()
    monkeypatch.setitem(sys.modules, "IPython", fake_ipython(None))                         # imported, no shell
    assert not progress.in_notebook()
    monkeypatch.delitem(sys.modules, "IPython")
    assert not progress.in_notebook()


@pytest.mark.parametrize("option", [True, "auto"])
def test_a_kernel_shows_a_tqdm_bar(kernel, capsys, option):
    res = simulate(loop(), (0, 4), progress=option)
    (bar,) = kernel
    assert bar.desc == "simulate (RK45)" and bar.closed
    assert bar.n == bar.total == 1000                              # reached the end exactly
    assert bar.postfix == "t = 4 / 4"
    assert res.success
    assert capsys.readouterr().err == ""                            # not the own bar beside it


def test_a_kernel_bar_stops_where_a_diverged_run_stopped(kernel):
    res = simulate(loop(gain=3.0), (0, 100), progress=True)
    (bar,) = kernel
    assert res.status == "diverged" and bar.closed
    assert bar.n == round(1000 * res.t_stop / 100) < bar.total


def test_no_bar_without_progress(kernel, capsys):
    simulate(loop(), (0, 1))
    simulate(loop(), (0, 1), progress=False)
    assert kernel == [] and capsys.readouterr() == ("", "")


def test_outside_a_kernel_the_own_bar(kernel, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "IPython", fake_ipython({"TerminalIPythonApp": {}}))
    simulate(loop(), (0, 1), progress=True)
    assert kernel == []
    assert "simulate (RK45) [" in capsys.readouterr().err


def test_a_kernel_without_tqdm_uses_the_own_bar(kernel, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "tqdm.auto", None)            # import tqdm.auto raises ImportError
    simulate(loop(), (0, 1), progress="auto")
    assert kernel == []
    assert "simulate (RK45) [" in capsys.readouterr().err


def test_a_kernel_counts_chunks_of_a_distributed_run(kernel):
    with ThreadPoolExecutor(2) as pool:
        res = simulate(loop(), (0, 1), params={"lag.tau": [0.5, 1.0, 1.5, 2.0]}, executor=pool, chunk_size=2,
                       progress=True)
    (bar,) = kernel
    assert res.success and bar.closed
    assert bar.total == bar.n == 2 and bar.postfix == ""


# -- the example notebook, executed ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """examples/notebooks/mrac.ipynb run headless in a python3 kernel of this interpreter, on this
    checkout's code (PYTHONPATH), with the inline backend (MPLBACKEND, set by the test run, removed)."""
    nb = nbformat.read(NOTEBOOK, as_version=4)
    committed = json.loads(NOTEBOOK.read_text())
    # One more cell (in memory only) tells which interpreter and which blockflow the kernel ran.
    nb.cells.append(nbformat.v4.new_code_cell("import sys, blockflow\nprint(sys.executable)\nprint(blockflow.__file__)"))
    tmp = tmp_path_factory.mktemp("nb")
    spec = tmp / "jupyter" / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (blockflow tests)", "language": "python"}))
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
    env["JUPYTER_PATH"] = os.pathsep.join([str(tmp / "jupyter"), *filter(None, [os.environ.get("JUPYTER_PATH")])])
    old = os.environ.get("JUPYTER_PATH")
    os.environ["JUPYTER_PATH"] = env["JUPYTER_PATH"]                 # where the client looks for kernel specs
    try:
        NotebookClient(nb, timeout=300, kernel_name="python3",
                       resources={"metadata": {"path": str(tmp)}}).execute(env=env)
    finally:
        if old is None:
            os.environ.pop("JUPYTER_PATH")
        else:
            os.environ["JUPYTER_PATH"] = old
    return committed, nb


def outputs(nb):
    return [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]


def test_the_kernel_ran_this_interpreter_on_this_checkout(executed):
    _, nb = executed
    executable, package = nb.cells[-1].outputs[0].text.split()
    assert Path(executable) == Path(sys.executable)
    assert Path(package) == ROOT / "blockflow" / "__init__.py"


def test_the_notebook_is_committed_without_outputs(executed):
    committed, _ = executed
    code = [cell for cell in committed["cells"] if cell["cell_type"] == "code"]
    assert code and all(cell["outputs"] == [] and cell["execution_count"] is None for cell in code)


def test_the_notebook_runs_without_errors(executed):
    _, nb = executed
    assert not [out for out in outputs(nb) if out.output_type == "error"]
    streams = "".join(out.text for out in outputs(nb) if out.output_type == "stream")
    assert "Traceback" not in streams


def test_the_notebook_shows_the_diagram_as_one_svg(executed):
    _, nb = executed
    shown = [out for out in outputs(nb) if "image/svg+xml" in out.get("data", {})]
    assert len(shown) == 1
    assert set(shown[0].data) == {"image/svg+xml", "text/plain"}    # no PNG of the diagram beside it
    texts = svg_texts(shown[0].data["image/svg+xml"])
    assert {"parameter_estimates", "plant_model", "reference_model", "feedback_loop"} <= set(texts)


def test_the_notebook_shows_the_results_block_and_system(executed):
    _, nb = executed
    html = [out.data["text/html"] for out in outputs(nb) if "text/html" in out.get("data", {})]
    results = [h for h in html if "<b>SimulationResult</b>" in h]
    assert len(results) == 2
    assert ">success<" in results[0] and "SRA1" in results[0]                      # S1, an SDE path
    assert ">diverged<" in results[1] and "diverged at t = 73" in results[1]       # S4, Rohrs' burst
    assert "feedback_loop.parameter_estimates.theta[0]" in results[0]
    assert any("<b>Sensor</b>" in h for h in html)
    assert any("<b>System</b>" in h for h in html)


def test_the_notebook_plots_and_shows_progress(executed):
    _, nb = executed
    assert sum("image/png" in out.get("data", {}) for out in outputs(nb)) == 2      # S1 and S4
    widgets = [out for out in outputs(nb) if "application/vnd.jupyter.widget-view+json" in out.get("data", {})]
    assert len(widgets) == 1 and "simulate (SRA1)" in widgets[0].data["text/plain"]   # tqdm's widget


def test_plain_reprs_stay_one_informative_line():
    system = compile(loop())
    assert repr(system) == "System(4 blocks, 1 states, 4 signals, 3 parameters)"
    assert repr(system.with_params({"lag.tau": [0.5, 1.0]})).endswith("3 parameters, 2 variants)")
    assert repr(system.with_backend("plain")).endswith(", backend 'plain')")
    d = Diagram()
    d.add("src", Const(1.0))
    d.add("hold", UnitDelay(0.5))
    d.connect("src.y", "hold.u")
    assert repr(compile(d)).endswith(", hybrid)")
    res = simulate(loop(gain=3.0), (0, 100))
    assert repr(res).startswith("SimulationResult(status='diverged', method='RK45', t=[0, ")
    assert repr(Sensor(0.005, noise=0.2)) == "Sensor(1/(tau s + 1), tau=0.005, noise sigma=0.2; u[1] -> y[1]; states x[1])"


def test_the_own_bar_ends_where_the_run_stopped(capsys):
    res = simulate(loop(gain=3.0), (0, 100), progress=True)
    last = capsys.readouterr().err.rstrip("\n").split("\r")[-1]
    assert res.status == "diverged"
    assert f"t = {res.t_stop:.4g} / 100" in last
    simulate(loop(), (0, 2), method="LSODA", progress=True)      # LSODA's last call may be short of t1
    assert "t = 2 / 2" in capsys.readouterr().err.rstrip("\n").split("\r")[-1]
