/* The run panel of `blockflow serve`'s page: the request, progress and cancel, the plot (uPlot).
 *
 * Uses what app.js defines (page, $, api, showError). The plot shows the series the server returned,
 * marks events (grey) and an early stop (red, at the divergence), and reports the timings of the run:
 * the server's (simulate, and the whole run in the worker) and the page's (Run pressed to plot drawn).
 */
"use strict";

function fillSignals(names) {
  const box = $("signals");
  const checked = new Set([...box.querySelectorAll("input:checked")].map((c) => c.value));
  box.innerHTML = "";
  for (const name of names) {
    const label = document.createElement("label");
    const check = document.createElement("input");
    check.type = "checkbox"; check.value = name; check.checked = checked.has(name);
    label.appendChild(check);
    label.appendChild(document.createTextNode(" " + name));
    box.appendChild(label);
  }
}

function parseSweep(text) {
  const sweep = {};
  for (const part of text.split(";").map((p) => p.trim()).filter(Boolean)) {
    const eq = part.indexOf("=");
    if (eq < 0) throw new Error(`sweep ${part}: expected block.param = [v1, v2, ...]`);
    sweep[part.slice(0, eq).trim()] = JSON.parse(part.slice(eq + 1));
  }
  return sweep;
}

async function startRun() {
  showError(null);
  page.timings = { click: performance.now() };
  let sweep;
  try { sweep = parseSweep($("sweep").value); } catch (error) { showError({ kind: "sweep", message: error.message }); return; }
  const request = {
    t_end: $("t-end").value === "" ? null : Number($("t-end").value),
    method: $("method").value || null,
    signals: [...$("signals").querySelectorAll("input:checked")].map((c) => c.value),
    sweep,
  };
  try {
    page.run = (await api("POST", "/api/run", request)).run;
  } catch (error) { showError(error); return; }
  $("run").disabled = true; $("cancel").disabled = false;
  setStatus("running", "running");
  poll(page.run);
}

function setStatus(text, kind) {
  $("run-status").textContent = text;
  $("run-status").className = kind || "";
}

async function poll(id) {
  let state;
  try { state = await api("GET", `/api/run/${id}`); } catch (error) { showError(error); return endRun(); }
  if (id !== page.run) return;
  if (state.state === "running") {
    const t0 = page.view.settings.tspan ? page.view.settings.tspan[0] : 0;
    if (state.t !== null) {
      $("progress").value = Math.min(1, (state.t - t0) / (state.t1 - t0));
      setStatus(`running: t = ${state.t.toPrecision(4)} / ${state.t1}`, "running");
    }
    setTimeout(() => poll(id), 100);
    return;
  }
  endRun();
  if (state.state === "done") {
    page.timings.reply = performance.now();
    page.timings.server_s = state.server_s;
    page.timings.simulate_s = state.reply.simulate_s;
    plot(state.reply);
  } else if (state.state === "error") {
    setStatus("error", "error");
    showError(state.error);
  } else {
    setStatus("cancelled", "");
    $("run-message").textContent = "the run was cancelled";
  }
}

function endRun() {
  $("run").disabled = false; $("cancel").disabled = true;
}

const COLOURS = ["#1e88e5", "#e53935", "#43a047", "#fb8c00", "#8e24aa", "#00897b", "#6d4c41", "#3949ab", "#c0ca33", "#d81b60"];

function plot(reply) {
  page.reply = reply;
  $("progress").value = 1;
  setStatus(reply.status, reply.status);
  $("run-message").textContent = `${reply.message} (method ${reply.method}` +
    (reply.events.length ? `, ${reply.events.length} events` : "") + ")";
  const t0 = reply.t.length ? reply.t[0] : 0;
  const tEnd = Math.max(Number($("t-end").value) || reply.t_stop, reply.t_stop);
  const opts = {
    width: Math.max(400, $("plot").clientWidth - 10), height: 300,
    scales: { x: { time: false, range: [t0, tEnd] },
      y: $("y-scale").value === "asinh" ? { distr: 4, asinh: 1 } : {} },
    axes: [{ label: "t" }, { label: "value", size: 70 }],
    series: [{ label: "t", value: (u, v) => (v == null ? "-" : v.toPrecision(6)) },
      ...reply.series.map((s, i) => ({ label: s.label, stroke: COLOURS[i % COLOURS.length], width: 1.5, spanGaps: false }))],
    legend: { live: true },
    hooks: { draw: [(u) => marks(u, reply)] },
  };
  const data = [reply.t, ...reply.series.map((s) => s.values)];
  if (page.plot) page.plot.destroy();
  $("plot").innerHTML = "";
  page.plot = new uPlot(opts, data, $("plot"));
  requestAnimationFrame(() => {
    page.timings.plotted = performance.now();
    page.timings.page_s = (page.timings.plotted - page.timings.click) / 1000;
    $("run-status").title = `server ${page.timings.server_s.toFixed(3)} s (simulate ${page.timings.simulate_s.toFixed(3)} s), ` +
      `Run to plot ${page.timings.page_s.toFixed(3)} s`;
    $("run-status").dataset.pageS = page.timings.page_s;
  });
}

function marks(u, reply) {
  const ctx = u.ctx, top = u.bbox.top, bottom = u.bbox.top + u.bbox.height;
  const line = (t, colour, dash, text) => {
    const x = u.valToPos(t, "x", true);
    ctx.save();
    ctx.strokeStyle = colour; ctx.setLineDash(dash); ctx.lineWidth = 1.5 * devicePixelRatio;
    ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, bottom); ctx.stroke();
    if (text) {
      ctx.fillStyle = colour; ctx.font = `${12 * devicePixelRatio}px sans-serif`;
      ctx.textAlign = "right";
      ctx.fillText(text, x - 4 * devicePixelRatio, top + 14 * devicePixelRatio);
    }
    ctx.restore();
  };
  for (const event of reply.events) line(event.t, "rgba(96,125,139,.7)", [2, 3], "");
  if (reply.status !== "success") line(reply.t_stop, "#c62828", [6, 4], `${reply.status} at t = ${reply.t_stop.toPrecision(4)}`);
}

function setupRun() {
  $("run").onclick = startRun;
  $("y-scale").onchange = () => page.reply && plot(page.reply);
  $("cancel").onclick = async () => {
    if (page.run === null) return;
    try { await api("POST", `/api/run/${page.run}/cancel`, {}); } catch (error) { showError(error); }
  };
}

