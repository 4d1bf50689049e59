"""The page on the MRAC file: the diagram drawn, a parameter refused, a block added, wired and saved, layout kept."""

import numpy as np
import pytest
from conftest import ADAPTER, ROOT, open_page, save_figure, select_block, serve_copy

import blockflow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = serve_copy(tmp_path_factory, ROOT / "examples" / "files" / "rohrs.json", "rohrs.json")
    yield s
    s.close()


@pytest.fixture
def page(browser, server):
    p = open_page(browser, server)
    yield p
    assert p.errors == []
    p.close()


def test_the_mrac_file_shows_11_blocks_and_15_wires(page, tmp_path):
    assert page.locator(".drawflow-node").count() == 11
    assert page.locator(".drawflow .connection").count() == 15
    assert page.text_content("#counts") == "11 blocks, 15 wires"
    names = page.eval_on_selector_all(".bf-name", "els => els.map(e => e.textContent)")
    assert "parameter_estimates" in names and "plant_model" in names
    # ports with their names and widths; the subsystem drawn as a box with its name
    adapter = page.evaluate(f"window.blockflow.idOf[{ADAPTER!r}]")
    labels = page.eval_on_selector_all(f"#node-{adapter} .bf-port", "els => els.map(e => e.textContent)")
    assert labels == ["e", "w [2]", "theta [2]"]
    assert page.text_content(".bf-group-title").startswith("feedback_loop")
    select_block(page, ADAPTER)                 # its parameters, states and arguments in the inspector
    assert page.input_value("#value-params-gamma") == "3.35"
    save_figure(page, tmp_path / "diagram.png", "serve_diagram.png")


def test_a_bad_gamma_shows_the_parameter_error_and_nothing_runs(page, server):
    select_block(page, ADAPTER)
    assert page.input_value("#value-params-gamma") == "3.35"
    page.fill("#value-params-gamma", "-1")
    page.press("#value-params-gamma", "Enter")
    page.wait_for_selector("#error:not([hidden])")
    text = page.text_content("#error")
    assert text.startswith("ParameterError:") and "GradientAdapter parameter 'gamma'" in text and ">= 0" in text
    assert "refused" in page.get_attribute("#value-params-gamma", "class")
    assert server.session.runs == {}                        # nothing ran
    gamma = server.session.data["blocks"]["feedback_loop"]["blocks"]["parameter_estimates"]["params"]["gamma"]
    assert gamma == 3.35                                    # and nothing changed


def drag(page, start, end):
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move((start[0] + end[0]) / 2, (start[1] + end[1]) / 2, steps=4)
    page.mouse.move(*end, steps=4)
    page.mouse.up()


def centre(page, selector):
    box = page.locator(selector).bounding_box()
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


def port(page, path, side, index=1):
    node = page.evaluate(f"window.blockflow.idOf[{path!r}]")
    return f"#node-{node} .{side}s .{side}_{index}"


def wires(server):
    return {tuple(w) for w in server.session.data["wires"]}


def test_add_a_gain_between_two_blocks_save_and_load_it_in_python(page, server):
    # Remove the wire r -> reference_model: click it, press Delete.
    ids = page.evaluate("[window.blockflow.idOf['r'], window.blockflow.idOf['reference_model']]")
    x, y = page.evaluate(f"""() => {{
        const path = document.querySelector('.connection.node_in_node-{ids[1]}.node_out_node-{ids[0]} .main-path');
        const p = path.getPointAtLength(path.getTotalLength() / 2), m = path.getScreenCTM();
        return [p.x * m.a + p.y * m.c + m.e, p.x * m.b + p.y * m.d + m.f];
    }}""")
    page.mouse.click(x, y)                       # on the wire's middle: it is selected
    page.keyboard.press("Delete")
    page.wait_for_function("() => window.blockflow.view.wires.length === 14")
    assert ("r.y", "reference_model.u") not in wires(server)
    # Add a Gain from the registry.
    page.select_option("#palette", "Gain")
    page.fill("#new-name", "g")
    page.fill("#new-args", '{"k": 1.0}')
    page.click("#add-block")
    page.wait_for_function("() => window.blockflow.idOf['g'] !== undefined && window.blockflow.selected === 'g'")
    # Wire r.y -> g.u and g.y -> reference_model.u by dragging from output to input.
    drag(page, centre(page, port(page, "r", "output")), centre(page, port(page, "g", "input")))
    page.wait_for_function("() => window.blockflow.view.wires.length === 15")
    drag(page, centre(page, port(page, "g", "output")), centre(page, port(page, "reference_model", "input")))
    page.wait_for_function("() => window.blockflow.view.wires.length === 16")
    assert {("r.y", "g.u"), ("g.y", "reference_model.u")} <= wires(server)
    page.fill("#save-name", "with_gain.json")
    page.click("#save-as")
    page.wait_for_function("() => document.getElementById('notice').textContent.startsWith('saved')")
    saved = server.session.path.parent / "with_gain.json"
    d = blockflow.load(saved)
    assert type(d.blocks["g"]).__name__ == "Gain" and d.source_of("reference_model.u") == "g.y"
    assert d.source_of("g.u") == "r.y"
    res = blockflow.simulate(d, (0, 5), rtol=1e-8, atol=1e-10)
    assert res.status == "success"
    # k = 1: the same loop as before, to rounding
    ref = blockflow.simulate(blockflow.load(ROOT / "examples" / "files" / "rohrs.json"), (0, 5), rtol=1e-8,
                             atol=1e-10, t_eval=res.t)
    assert np.allclose(res.get("reference_model.y"), ref.get("reference_model.y"), rtol=0, atol=1e-9)


def test_a_width_mismatch_is_refused_at_connect(page, server):
    before = wires(server)
    drag(page, centre(page, port(page, ADAPTER, "output")), centre(page, port(page, "feedback_loop.sensor", "input")))
    page.wait_for_selector("#error:not([hidden])")
    assert "width mismatch" in page.text_content("#error")
    assert wires(server) == before


def test_dragging_a_block_keeps_its_position_in_the_file(page, server):
    node = page.evaluate("window.blockflow.idOf['n']")
    x0, y0 = page.evaluate(f"[window.blockflow.editor.getNodeFromId({node}).pos_x, "
                           f"window.blockflow.editor.getNodeFromId({node}).pos_y]")
    start = centre(page, f"#node-{node} .bf-name")
    drag(page, start, (start[0] + 60, start[1] + 120))
    page.wait_for_function("() => window.blockflow.view.layout.positions && "
                           "window.blockflow.view.layout.positions.n !== undefined")
    x, y = server.session.data["layout"]["positions"]["n"]
    assert x > x0 and y > y0
    page.click("#save")
    page.wait_for_function("() => document.getElementById('notice').textContent.startsWith('saved')")
    assert blockflow.load(server.session.path).layout["positions"]["n"] == [x, y]


def test_a_subsystem_collapses_to_one_block_and_expands(page):
    page.click("[data-collapse='feedback_loop']")
    page.wait_for_function("() => window.blockflow.view.blocks.length < 11")
    names = page.eval_on_selector_all(".bf-name", "els => els.map(e => e.textContent)")
    assert "feedback_loop" in names and "plant_model" not in names
    loop = page.evaluate("window.blockflow.idOf['feedback_loop']")
    labels = page.eval_on_selector_all(f"#node-{loop} .bf-port", "els => els.map(e => e.textContent)")
    assert labels == ["r", "ym", "n", "yp", "y_hat"]
    page.click("[data-expand='feedback_loop']")
    page.wait_for_function("() => window.blockflow.view.subsystems.every(s => !s.collapsed)")
