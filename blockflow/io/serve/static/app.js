/* The page of `blockflow serve`: the diagram (Drawflow), the block inspector, runs and plots (uPlot).
 *
 * The server holds the diagram; every change is one JSON request, and the page redraws from the view
 * the server answers with (a refused change answers with the error, which the page shows). The page
 * runs nothing of the diagram itself and loads nothing from outside this server.
 */
"use strict";

const page = {
  editor: null, view: null, palette: [], idOf: {}, pathOf: {}, rendering: false, selected: null,
  run: null, reply: null, plot: null, timings: {}, loadedMs: null, errors: 0,
};
window.blockflow = page;          // read by the browser tests (and handy in the console)

const $ = (id) => document.getElementById(id);

function escapeHtml(text) {
  return String(text).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}

async function api(method, url, body) {
  const options = { method, headers: {} };
  if (body !== undefined) {
    options.headers["Content-Type"] = "application/json";
    options.body = JSON.stringify(body);
  }
  const response = await fetch(url, options);
  const data = await response.json();
  if (!response.ok) {
    const error = new Error(data.error ? data.error.message : response.statusText);
    error.kind = data.error ? data.error.kind : "HTTP " + response.status;
    throw error;
  }
  return data;
}

function showError(error) {
  const box = $("error");
  if (!error) { box.hidden = true; box.textContent = ""; return; }
  page.errors += 1;
  box.textContent = (error.kind ? error.kind + ": " : "") + error.message;
  box.hidden = false;
}

function notice(text) {
  $("notice").textContent = text;
}

/* -- the diagram --------------------------------------------------------------------------------- */

function nodeHtml(block) {
  const kind = block.kind === "subsystem" ? "subsystem (collapsed)" : block.type;
  const fold = block.kind === "subsystem"
    ? `<button type="button" class="bf-fold" data-expand="${escapeHtml(block.path)}">expand</button>` : "";
  return `<div class="bf-body"><div class="bf-name">${escapeHtml(block.name)}</div>` +
    `<div class="bf-kind">${escapeHtml(kind)}</div>${fold}</div>`;
}

function labelPorts(id, block) {
  const node = document.getElementById("node-" + id);
  const put = (selector, port) => {
    const dot = node.querySelector(selector);
    if (!dot) return;
    const label = document.createElement("span");
    label.className = "bf-port";
    label.textContent = port.width === 1 ? port.name : `${port.name} [${port.width}]`;
    dot.appendChild(label);
    dot.title = `${block.path}.${port.name} (width ${port.width})`;
  };
  block.inputs.forEach((port, i) => put(`.inputs .input_${i + 1}`, port));
  block.outputs.forEach((port, i) => put(`.outputs .output_${i + 1}`, port));
}

function portRef(id, cls, side) {
  const block = page.view.blocks.find((b) => b.path === page.pathOf[id]);
  const index = parseInt(cls.split("_")[1], 10) - 1;
  const port = (side === "in" ? block.inputs : block.outputs)[index];
  return `${block.path}.${port.name}`;
}

function portClass(ref, side) {
  const dot = ref.lastIndexOf(".");
  const path = ref.slice(0, dot), name = ref.slice(dot + 1);
  const block = page.view.blocks.find((b) => b.path === path);
  const ports = side === "in" ? block.inputs : block.outputs;
  return [page.idOf[path], `${side === "in" ? "input" : "output"}_${ports.findIndex((p) => p.name === name) + 1}`];
}

function render(view) {
  page.view = view;
  page.rendering = true;
  try {
    page.editor.clear();
    page.idOf = {}; page.pathOf = {};
    for (const block of view.blocks) {
      const classes = ["bf", block.kind === "subsystem" ? "subsystem" : "",
        block.inputs.length === 0 ? "source" : "", block.outputs.length === 0 ? "sink" : ""].filter(Boolean).join(" ");
      const id = page.editor.addNode(block.path, block.inputs.length, block.outputs.length, block.x, block.y,
        classes, { path: block.path }, nodeHtml(block));
      page.idOf[block.path] = id; page.pathOf[id] = block.path;
      labelPorts(id, block);
    }
    for (const wire of view.wires) {
      const [outId, outCls] = portClass(wire.src, "out");
      const [inId, inCls] = portClass(wire.dst, "in");
      page.editor.addConnection(outId, inId, outCls, inCls);
      if (wire.through) {
        const svg = document.querySelector(`.connection.node_in_node-${inId}.node_out_node-${outId}.${outCls}.${inCls}`);
        if (svg) svg.classList.add("through");
      }
    }
  } finally {
    page.rendering = false;
  }
  drawGroups();
  $("file-name").textContent = view.file;
  $("dirty").textContent = view.dirty ? " ●" : "";
  $("counts").textContent = `${view.blocks.length} blocks, ${view.wires.length} wires`;
  fillSignals(view.signals);
  fillParents(view.subsystems);
  if (!$("t-end").value && view.settings.tspan) $("t-end").value = view.settings.tspan[1];
  if (page.selected && page.idOf[page.selected] === undefined) page.selected = null;
  inspect(page.selected);
}

function nodeBox(path) {
  const node = page.editor.getNodeFromId(page.idOf[path]);
  const el = document.getElementById("node-" + page.idOf[path]);
  return { x: node.pos_x, y: node.pos_y, w: el.offsetWidth, h: el.offsetHeight };
}

function drawGroups() {
  const canvas = page.editor.precanvas;
  canvas.querySelectorAll(".bf-group").forEach((el) => el.remove());
  const expanded = page.view.subsystems.filter((s) => !s.collapsed);
  // Innermost last, so that an inner box is drawn over its outer one.
  expanded.sort((a, b) => a.path.split(".").length - b.path.split(".").length);
  for (const sub of expanded) {
    const inside = page.view.blocks.filter((b) => b.path.startsWith(sub.path + "."));
    if (!inside.length) continue;
    const boxes = inside.map((b) => nodeBox(b.path));
    const depth = 18;
    const x0 = Math.min(...boxes.map((b) => b.x)) - depth, y0 = Math.min(...boxes.map((b) => b.y)) - depth - 8;
    const x1 = Math.max(...boxes.map((b) => b.x + b.w)) + depth, y1 = Math.max(...boxes.map((b) => b.y + b.h)) + depth + 36;
    const group = document.createElement("div");
    group.className = "bf-group";
    group.dataset.path = sub.path;
    Object.assign(group.style, { left: x0 + "px", top: y0 + "px", width: (x1 - x0) + "px", height: (y1 - y0) + "px" });
    // The title is the canvas's own child, above the wires (the box is below them), so that it can be clicked.
    const title = document.createElement("div");
    title.className = "bf-group bf-group-title";
    title.textContent = sub.path;
    Object.assign(title.style, { left: (x0 + 8) + "px", top: (y0 - 22) + "px" });
    const fold = document.createElement("button");
    fold.type = "button"; fold.textContent = "collapse"; fold.dataset.collapse = sub.path;
    title.appendChild(fold);
    canvas.insertBefore(group, canvas.firstChild);
    canvas.appendChild(title);
  }
}

async function change(request) {
  try {
    const view = await api("POST", "/api/edit", request);
    showError(null);
    render(view);
    return true;
  } catch (error) {
    showError(error);
    render(page.view);           // undo what Drawflow drew (a refused wire, a removed node)
    return false;
  }
}

function fit() {
  /* Zoom and pan so that every block is in view (never zooming in past 1). */
  const e = page.editor, blocks = page.view.blocks;
  if (!blocks.length) return;
  const boxes = blocks.map((b) => nodeBox(b.path));
  const x0 = Math.min(...boxes.map((b) => b.x)) - 70, y0 = Math.min(...boxes.map((b) => b.y)) - 50;
  const x1 = Math.max(...boxes.map((b) => b.x + b.w)) + 70, y1 = Math.max(...boxes.map((b) => b.y + b.h)) + 70;
  const W = e.precanvas.clientWidth, H = e.precanvas.clientHeight;
  const z = Math.min(1, W / (x1 - x0), H / (y1 - y0));
  // The canvas scales about its centre (Drawflow's transform origin): screen = T + c + z (p - c).
  e.zoom = e.zoom_last_value = z;
  e.canvas_x = -W / 2 - z * (x0 - W / 2) + (W - z * (x1 - x0)) / 2;
  e.canvas_y = -H / 2 - z * (y0 - H / 2);
  e.precanvas.style.transform = `translate(${e.canvas_x}px, ${e.canvas_y}px) scale(${z})`;
}

function collapsed() {
  return page.view.subsystems.filter((s) => s.collapsed).map((s) => s.path);
}

let moveTimer = null;
function positionsChanged() {
  drawGroups();
  clearTimeout(moveTimer);
  moveTimer = setTimeout(() => {
    const positions = {};
    for (const block of page.view.blocks) {
      const node = page.editor.getNodeFromId(page.idOf[block.path]);
      positions[block.path] = [Math.round(node.pos_x), Math.round(node.pos_y)];
    }
    change({ op: "layout", positions });
  }, 150);
}

function setupEditor() {
  const editor = new Drawflow($("drawflow"));
  editor.reroute = false;
  editor.curvature = 0.35;
  editor.zoom_min = 0.3;
  // A wire that runs backwards (a feedback wire: its input left of its output) is drawn below the blocks,
  // out of the output to the right, under, and into the input from the left, so that the loop shows.
  const curve = editor.createCurvature.bind(editor);
  editor.createCurvature = (sx, sy, ex, ey, value, type) => {
    if (type !== "openclose" || ex > sx - 10) return curve(sx, sy, ex, ey, value, type);
    const low = Math.max(sy, ey) + 48, r = 36;
    return ` M ${sx} ${sy} C ${sx + r} ${sy} ${sx + r} ${low} ${sx} ${low} L ${ex} ${low}` +
      ` C ${ex - r} ${low} ${ex - r} ${ey} ${ex} ${ey}`;
  };
  editor.start();
  page.editor = editor;
  // Drawflow listens for Delete on its container, but its mousedown handler keeps the focus from moving
  // there: give it the focus, unless the click is in a field of a block.
  $("drawflow").addEventListener("mousedown", (event) => {
    if (!["INPUT", "TEXTAREA", "SELECT", "BUTTON"].includes(event.target.tagName)) $("drawflow").focus();
  }, true);
  editor.on("nodeMoved", () => positionsChanged());
  editor.on("nodeSelected", (id) => inspect(page.pathOf[id]));
  editor.on("nodeRemoved", (id) => {
    if (page.rendering) return;
    change({ op: "remove", path: page.pathOf[id] });
  });
  editor.on("connectionCreated", (c) => {
    if (page.rendering) return;
    change({ op: "connect", src: portRef(c.output_id, c.output_class, "out"), dst: portRef(c.input_id, c.input_class, "in") });
  });
  editor.on("connectionRemoved", (c) => {
    if (page.rendering) return;
    change({ op: "disconnect", src: portRef(c.output_id, c.output_class, "out"), dst: portRef(c.input_id, c.input_class, "in") });
  });
  $("drawflow").addEventListener("click", (event) => {
    const target = event.target;
    if (target.dataset && target.dataset.collapse) {
      change({ op: "layout", collapsed: [...collapsed(), target.dataset.collapse] });
    } else if (target.dataset && target.dataset.expand) {
      change({ op: "layout", collapsed: collapsed().filter((p) => p !== target.dataset.expand) });
    }
  });
  $("zoom-in").onclick = () => editor.zoom_in();
  $("zoom-out").onclick = () => editor.zoom_out();
  $("relayout").onclick = async () => { await change({ op: "relayout" }); fit(); };
  $("fit").onclick = () => fit();
}

/* -- the inspector -------------------------------------------------------------------------------- */

function valueRow(table, block, section, name, value) {
  const row = table.insertRow();
  row.insertCell().textContent = name;
  const input = document.createElement("input");
  input.className = "value";
  input.value = JSON.stringify(value);
  input.dataset.section = section; input.dataset.name = name;
  input.id = `value-${section}-${name}`;
  const set = async () => {
    let parsed;
    try {
      parsed = JSON.parse(input.value);
    } catch (error) {
      input.classList.add("refused");
      showError({ kind: "not JSON", message: `${name}: ${input.value} is not a number or a list of numbers` });
      return;
    }
    const ok = await change({ op: "set_value", path: block.path, section, name, value: parsed });
    const again = document.getElementById(input.id);
    if (!ok && again) { again.value = input.value; again.classList.add("refused"); }
  };
  input.addEventListener("keydown", (event) => { if (event.key === "Enter") set(); });
  row.insertCell().appendChild(input);
  const button = document.createElement("button");
  button.type = "button"; button.textContent = "Set"; button.onclick = set;
  row.insertCell().appendChild(button);
}

function inspect(path) {
  page.selected = path || null;
  const block = path ? page.view.blocks.find((b) => b.path === path) : null;
  $("block-details").hidden = !block;
  if (!block) return;
  $("block-title").textContent = block.path;
  $("block-type").textContent = block.kind === "subsystem" ? "a collapsed subsystem: expand it to edit its blocks"
    : `${block.type}: inputs ${block.inputs.map((p) => `${p.name} [${p.width}]`).join(", ") || "none"}; ` +
      `outputs ${block.outputs.map((p) => `${p.name} [${p.width}]`).join(", ") || "none"}`;
  for (const [section, table] of [["params", $("block-params")], ["states", $("block-states")]]) {
    table.innerHTML = "";
    for (const [name, value] of Object.entries(block[section])) valueRow(table, block, section, name, value);
  }
  $("block-args").value = JSON.stringify(block.args, null, 1);
  $("block-args").disabled = $("apply-args").disabled = block.kind === "subsystem";
}

function setupInspector() {
  $("apply-args").onclick = () => {
    let args;
    try { args = JSON.parse($("block-args").value); } catch (error) {
      showError({ kind: "not JSON", message: "the arguments are not a JSON object" }); return;
    }
    change({ op: "set_args", path: page.selected, args });
  };
  $("remove-block").onclick = () => page.selected && change({ op: "remove", path: page.selected });
}

/* -- adding blocks, saving --------------------------------------------------------------------------- */

function fillParents(subsystems) {
  const select = $("new-parent"), current = select.value;
  select.innerHTML = '<option value="">top</option>' + subsystems.filter((s) => !s.collapsed)
    .map((s) => `<option>${escapeHtml(s.path)}</option>`).join("");
  select.value = [...select.options].some((o) => o.value === current) ? current : "";
}

async function setupPalette() {
  page.palette = await api("GET", "/api/palette");
  $("palette").innerHTML = page.palette.map((p) => `<option>${escapeHtml(p.type)}</option>`).join("");
  const show = () => {
    const entry = page.palette.find((p) => p.type === $("palette").value);
    $("signature").textContent = entry ? `${entry.signature}: ${entry.summary}` : "";
    $("signature").title = $("signature").textContent;
  };
  $("palette").onchange = show;
  if (page.palette.some((p) => p.type === "Gain")) $("palette").value = "Gain";
  show();
  $("add-block").onclick = async () => {
    let args = {};
    const text = $("new-args").value.trim();
    if (text) {
      try { args = JSON.parse(text); } catch (error) {
        showError({ kind: "not JSON", message: `arguments ${text} are not a JSON object such as {"k": 2.0}` }); return;
      }
    }
    const parent = $("new-parent").value, name = $("new-name").value.trim();
    if (await change({ op: "add", parent, name, type: $("palette").value, args })) {
      const path = parent ? `${parent}.${name}` : name;
      const area = $("drawflow").getBoundingClientRect(), e = page.editor;
      const x = (area.width / 2 - e.canvas_x) / e.zoom - 100, y = (area.height / 3 - e.canvas_y) / e.zoom;
      await change({ op: "layout", positions: { [path]: [Math.round(x), Math.round(y)] } });
      inspect(path);
    }
  };
}

function setupSave() {
  const save = async (name) => {
    try {
      const reply = await api("POST", "/api/save", { name });
      notice(`saved ${reply.saved}`);
      showError(null);
      render(await api("GET", "/api/diagram"));
    } catch (error) { showError(error); }
  };
  $("save").onclick = () => save(null);
  $("save-as").onclick = () => save($("save-name").value.trim());
}

/* -- start ------------------------------------------------------------------------------------------------ */

async function main() {
  setupEditor();
  setupInspector();
  setupSave();
  setupRun();
  try {
    const [view] = await Promise.all([api("GET", "/api/diagram"), setupPalette()]);
    render(view);
    fit();
  } catch (error) {
    showError(error);
  }
  page.loadedMs = performance.now();
  document.body.dataset.ready = "1";
}

// runs.js (the run panel) is a deferred script too: start once both have run.
document.addEventListener("DOMContentLoaded", main);
