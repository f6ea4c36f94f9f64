"use strict";
// The tethersim dashboard page. Frames (sitl/telemetry/dashboard_frame.py) arrive on the /ws websocket; the
// charts keep the last WINDOW_S seconds; the 3D view shows the latest tether shape (east, north, up).
// Only what changed is redrawn: a chart whose values did not move since it was last drawn (a landed
// vehicle's motors, a steady mode) waits, and only slides its time axis every SLIDE_MS.

const WINDOW_S = 60;
const SLIDE_MS = 1000;
const at = (v, i) => (Array.isArray(v) ? v[i] : null);
const fixed = (v, digits) => (typeof v === "number" && isFinite(v) ? v.toFixed(digits) : "–");

// Each chart: an id, a title and, given a frame, the [name, value-of-frame] pairs it plots.
const CHARTS = [
  {id: "altitude", title: "altitude, up (m)", traces: () => [
    ["truth", f => f.altitude], ["estimate", f => f.altitude_estimate], ["setpoint", f => f.altitude_setpoint]]},
  {id: "error", title: "position error, truth − setpoint (m)", traces: () => [
    ["north", f => at(f.position_error, 0)], ["east", f => at(f.position_error, 1)],
    ["down", f => at(f.position_error, 2)], ["|error|", f => f.position_error_norm]]},
  {id: "attitude", title: "attitude (deg): truth, and estimate dotted", traces: () => [
    ["roll", f => at(f.attitude, 0)], ["pitch", f => at(f.attitude, 1)], ["yaw", f => at(f.attitude, 2)],
    ["roll est.", f => at(f.attitude_estimate, 0), "dot"], ["pitch est.", f => at(f.attitude_estimate, 1), "dot"],
    ["yaw est.", f => at(f.attitude_estimate, 2), "dot"]]},
  {id: "links", title: "link polar angle from down (deg)", traces: f => {
    const n = (f.link_angles || []).length;
    return [...new Set([0, Math.floor((n - 1) / 2), n - 1])].filter(i => i >= 0)
      .map(i => [`link ${i + 1}`, g => at(g.link_angles, i)]);
  }},
  {id: "tension", title: "tether tension (N)", traces: () => [
    ["at vehicle", f => f.tension_vehicle], ["at anchor", f => f.tension_anchor],
    ["at the winch drum", f => f.winch_tension]]},
  {id: "winch", title: "winch: cable out (m) and line speed (m/s, + pays out)", traces: () => [
    ["cable out", f => f.winch_length], ["line speed", f => f.winch_speed, "solid", "y2"]]},
  {id: "motors", title: "motor commands (0..1)", traces: f =>
    (f.motors || []).map((_, i) => [`motor ${i + 1}`, g => at(g.motors, i)])},
  {id: "mode", title: "mode and armed", traces: () => [
    ["mode", f => f.mode], ["armed", f => (f.armed == null ? null : (f.armed ? 1 : 0)), "solid", "y2"]]},
  {id: "rtf", title: "real-time factor (sim s / wall s)", traces: () => [["real-time factor", f => f.rtf]]},
];

// For tests and the curious: passes (draw calls, one per animation frame with news), and per chart
// (and "view3d") how often it was redrawn because its values changed and because its time axis slid;
// histories: how many the server sent (each rebuilds every chart's buffer: a change for each).
const state = {frames: 0, last: null, vehicle: null, socket: null, drawPending: false, buffers: {}, trail: [],
               passes: 0, draws: {}, drawn3d: null, histories: 0};

function count(id, reason) {
  const c = state.draws[id] = state.draws[id] || {changed: 0, slid: 0};
  c[reason] += 1;
}
window.tethersimDashboard = state;
state.moved = moved;  // what counts as a change, for tests that judge the redraws as the page does

function resetBuffers() {
  state.buffers = {};
  state.trail = [];
  state.drawn3d = null;
}

// A value moved when it appeared, disappeared or changed beyond what the charts can show.
function moved(before, after) {
  if (before === undefined) return true;
  if (typeof before === "number" && typeof after === "number") {
    return Math.abs(after - before) > 1e-4 * Math.max(1, Math.abs(before));
  }
  return before !== after;
}

function addFrame(f) {
  const x = f.t * 1000;
  for (const chart of CHARTS) {
    const traces = chart.traces(f);
    const signature = traces.map(t => t[0]).join("|");
    let b = state.buffers[chart.id];
    if (!b || (b.signature !== signature && traces.length > 0)) {
      b = state.buffers[chart.id] = {signature, traces, x: [], ys: traces.map(() => []), changed: true,
                                     drawnAt: -Infinity};
    }
    b.x.push(x);
    b.traces.forEach((t, i) => {
      const value = t[1](f) ?? null;
      const y = b.ys[i];
      if (moved(y.length ? y[y.length - 1] : undefined, value)) b.changed = true;
      y.push(value);
    });
    const cutoff = x - WINDOW_S * 1000;
    let drop = 0;
    while (drop < b.x.length && b.x[drop] < cutoff) drop++;
    if (drop) { b.x.splice(0, drop); b.ys.forEach(y => y.splice(0, drop)); }
  }
  if (Array.isArray(f.position)) state.trail.push([x, f.position]);
  while (state.trail.length && state.trail[0][0] < x - WINDOW_S * 1000) state.trail.shift();
}

function setText(id, text, cls) {
  const el = document.getElementById(id);
  if (el.textContent !== text) el.textContent = text;
  if (cls !== undefined && el.className !== cls) el.className = cls;
}

function showValues(f) {
  setText("sim-time", fixed(f.sim_time, 2));
  setText("mode", f.mode ?? "–");
  setText("armed", f.armed == null ? "–" : (f.armed ? "ARMED" : "disarmed"), f.armed ? "armed" : "");
  setText("altitude", fixed(f.altitude, 2));
  setText("position-error", fixed(f.position_error_norm, 2));
  setText("tension", fixed(f.tension_vehicle, 2));
  setText("winch", f.winch_mode == null ? "–" : `${f.winch_mode} ${fixed(f.winch_length, 1)} m`);
  const a = Array.isArray(f.anchor) ? f.anchor : null;
  setText("base", a === null ? "–" : `${f.base_kind ?? "fixed"} ${fixed(a[0], 1)}, ${fixed(a[1], 1)}, ${fixed(-a[2], 1)}`);
  setText("rtf", fixed(f.rtf, 2));
  setText("sim-status", f.sim_status ?? "–");
  const ages = [f.truth_age, f.mavlink_age].filter(a => typeof a === "number");
  const freshest = ages.length ? Math.min(...ages) : null;
  if (freshest !== null && freshest < 1.5) setText("connection", "live", "live");
  else setText("connection", freshest === null ? "no data yet" : `no data for ${freshest.toFixed(0)} s`, "stale");
  const select = document.getElementById("vehicle");
  const names = f.vehicles || [f.vehicle];
  if (select.options.length !== names.length || [...select.options].some((o, i) => o.value !== names[i])) {
    select.innerHTML = "";
    for (const name of names) select.add(new Option(name, name));
  }
  select.value = f.vehicle;
}

function chartLayout(chart, now) {
  const layout = {
    title: {text: chart.title, font: {size: 13}, x: 0.01}, margin: {l: 46, r: 12, t: 28, b: 26},
    xaxis: {type: "date", range: [now - WINDOW_S * 1000, now], tickformat: "%H:%M:%S"}, showlegend: true,
    legend: {orientation: "h", y: -0.18, font: {size: 10}}, uirevision: chart.id,
    datarevision: state.frames,  // the buffers grow in place: tell Plotly they changed
  };
  if (chart.id === "mode") {
    layout.margin.r = 70;
    layout.yaxis = {type: "category", automargin: true};
    layout.yaxis2 = {overlaying: "y", side: "right", range: [-0.1, 1.1], tickvals: [0, 1],
                     ticktext: ["disarmed", "armed"]};
  }
  return layout;
}

// Equal ranges on the three axes (metres look like metres), snapped to whole metres so that the view
// does not twitch with every sample; the ground (up = 0) is always in view.
function cubeAround(points) {
  if (!points.length) return [[-1, 1], [-1, 1], [0, 2]];
  const lo = [0, 1, 2].map(k => Math.min(...points.map(p => p[k])));
  const hi = [0, 1, 2].map(k => Math.max(...points.map(p => p[k])));
  lo[2] = Math.min(lo[2], 0);
  const half = Math.ceil(Math.max(1, ...[0, 1, 2].map(k => (hi[k] - lo[k]) / 2)) + 0.5);
  return [0, 1, 2].map(k => {
    const centre = k === 2 ? lo[2] + half : Math.round((lo[k] + hi[k]) / 2);
    return [centre - half, centre + half];
  });
}

function draw3d(f) {
  const enu = p => [p[1], p[0], -p[2]];
  const nodes = (f.nodes || []).map(enu);
  const traces = [{type: "scatter3d", mode: "lines+markers", name: "tether", x: nodes.map(p => p[0]),
                   y: nodes.map(p => p[1]), z: nodes.map(p => p[2]), marker: {size: 2.5, color: "#e67e22"},
                   line: {width: 4, color: "#e67e22"}}];
  if (Array.isArray(f.position)) {
    const v = enu(f.position);
    traces.push({type: "scatter3d", mode: "markers", name: "vehicle", x: [v[0]], y: [v[1]], z: [v[2]],
                 marker: {size: 7, color: "#2c3e50"}});
    if (Array.isArray(f.forward)) {
      const fw = enu(f.forward);
      traces.push({type: "scatter3d", mode: "lines", name: "heading", x: [v[0], v[0] + 0.6 * fw[0]],
                   y: [v[1], v[1] + 0.6 * fw[1]], z: [v[2], v[2] + 0.6 * fw[2]], line: {width: 6, color: "#c0392b"}});
    }
  }
  if (Array.isArray(f.anchor)) {
    const a = enu(f.anchor);
    traces.push({type: "scatter3d", mode: "markers", name: "anchor", x: [a[0]], y: [a[1]], z: [a[2]],
                 marker: {size: 5, symbol: "square", color: "#7f8c8d"}});
  }
  const trail = state.trail.map(([, p]) => enu(p));
  const markers = traces.slice(1).flatMap(t => t.x.map((x, i) => [x, t.y[i], t.z[i]]));
  const scene = cubeAround([...nodes, ...trail, ...markers]);
  traces.push({type: "scatter3d", mode: "lines", name: "track (60 s)", x: trail.map(p => p[0]),
               y: trail.map(p => p[1]), z: trail.map(p => p[2]), line: {width: 2, color: "#3498db"}});
  Plotly.react("view3d", traces, {
    title: {text: "vehicle and tether (east, north, up; m) — drag to rotate", font: {size: 13}},
    margin: {l: 0, r: 0, t: 30, b: 0}, uirevision: "keep-camera", legend: {x: 0, y: 1},
    scene: {aspectmode: "cube", xaxis: {title: {text: "east"}, range: scene[0]},
            yaxis: {title: {text: "north"}, range: scene[1]}, zaxis: {title: {text: "up"}, range: scene[2]}},
  });
}

// What the 3D view shows, to the millimetre: it is redrawn when this changes (or its track slides).
function shape3d(f) {
  const mm = v => (Array.isArray(v) ? v.map(x => Math.round(x * 1000)) : null);
  return JSON.stringify([(f.nodes || []).map(mm), mm(f.position), mm(f.forward), mm(f.anchor)]);
}

function draw() {
  state.drawPending = false;
  const f = state.last;
  if (!f) return;
  const now = f.t * 1000;
  state.passes += 1;
  for (const chart of CHARTS) {
    const b = state.buffers[chart.id];
    if (!b || (!b.changed && now - b.drawnAt < SLIDE_MS)) continue;
    count(chart.id, b.changed ? "changed" : "slid");
    b.changed = false;
    b.drawnAt = now;
    const data = b.traces.map((t, i) => ({
      type: "scatter", mode: "lines", name: t[0], x: b.x, y: b.ys[i], yaxis: t[3] || "y",
      line: {dash: t[2] || "solid", width: 1.5, shape: chart.id === "mode" ? "hv" : "linear"},
    }));
    Plotly.react(`chart-${chart.id}`, data, chartLayout(chart, now), {displayModeBar: false});
  }
  const shape = shape3d(f);
  const changed = state.drawn3d === null || shape !== state.drawn3d.shape;
  if (changed || now - state.drawn3d.at >= SLIDE_MS) {
    count("view3d", changed ? "changed" : "slid");
    state.drawn3d = {shape, at: now};
    draw3d(f);
  }
}

function scheduleDraw() {
  if (!state.drawPending) {
    state.drawPending = true;
    requestAnimationFrame(draw);
  }
}

function onMessage(event) {
  const message = JSON.parse(event.data);
  if (message.type === "history") {
    state.histories += 1;
    resetBuffers();
    state.vehicle = message.vehicle;
    for (const f of message.frames) addFrame(f);
  } else if (message.type === "frame") {
    // After the user chose another vehicle, frames of the old one may still be on their way.
    if (state.vehicle && message.frame.vehicle !== state.vehicle) return;
    state.vehicle = message.frame.vehicle;
    state.frames += 1;
    state.last = message.frame;
    addFrame(message.frame);
    showValues(message.frame);
    scheduleDraw();
  } else if (message.type === "waiting") {
    setText("connection", "waiting for telemetry", "stale");
  }
}

function connect(delay = 1000) {
  const params = state.vehicle ? `?vehicle=${encodeURIComponent(state.vehicle)}` : "";
  const socket = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws${params}`);
  state.socket = socket;
  socket.onopen = () => { delay = 1000; };
  socket.onmessage = onMessage;
  socket.onclose = () => {
    setText("connection", "dashboard server unreachable; retrying", "down");
    setTimeout(() => connect(Math.min(delay * 2, 5000)), delay);
  };
}

function setup() {
  const container = document.getElementById("charts");
  for (const chart of CHARTS) {
    const div = document.createElement("div");
    div.className = "chart";
    div.id = `chart-${chart.id}`;
    container.appendChild(div);
  }
  document.getElementById("vehicle").addEventListener("change", event => {
    state.vehicle = event.target.value;
    resetBuffers();
    if (state.socket && state.socket.readyState === WebSocket.OPEN) {
      state.socket.send(JSON.stringify({vehicle: state.vehicle}));
    }
  });
  connect();
}

setup();
