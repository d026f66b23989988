// The play page: draws the state the server streams, sends the person's held keys.
// The simulation runs on the server; this page only interpolates between the last two states.
"use strict";

const KEYMAP = {
  ArrowLeft: "left", KeyA: "left", ArrowRight: "right", KeyD: "right",
  ArrowUp: "up", KeyW: "up", ArrowDown: "down", KeyS: "down",
};
const COLORS = ["#f2bf1a", "#4dbf59", "#9959d9", "#33b3cc"];
const KEEP = 1000; // latency samples kept (bounded memory)

// What tests and the latency benchmark read.
const stats = window.__ssrl = {
  setup: null, state: null, states: 0, frames: 0, role: null, errors: [], trialEnds: [],
  input: [], frame: [], firstFrameAt: null, lastFrameAt: null,
};
function keep(list, value) { list.push(value); if (list.length > KEEP) list.shift(); }

const canvas = document.getElementById("view");
const ctx = canvas.getContext("2d");
const el = (id) => document.getElementById(id);
let ws = null, seq = 0, prev = null, cur = null, curAt = 0, pendingDraw = [];
const pressed = new Map(); // seq -> time of the key event
const held = new Set();

function connect() {
  const role = new URLSearchParams(location.search).has("watch") ? "watch" : "play";
  ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { send({ type: "hello", role }); el("status").textContent = "connected"; };
  ws.onclose = () => { el("status").textContent = "disconnected: reload to reconnect"; };
  ws.onmessage = (ev) => receive(JSON.parse(ev.data), performance.now());
}

function send(msg) { if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg)); }

function receive(msg, at) {
  if (msg.type === "setup") { stats.setup = msg; return; }
  if (msg.type === "role") {
    stats.role = msg.role;
    el("role").textContent = msg.role === "play" ? "" : "watching: another window steers";
    return;
  }
  if (msg.type === "error") { keep(stats.errors, msg.error); el("error").textContent = msg.error; return; }
  if (msg.type === "trial_end") {
    keep(stats.trialEnds, msg.row);
    el("status").textContent = `trial ${msg.row.trial}: ${msg.row.status}. Space for the next`;
    return;
  }
  if (msg.type !== "state") return;
  stats.states += 1;
  if (msg.applied !== null && msg.applied !== undefined) {
    for (const [s, t] of pressed) {
      if (s <= msg.applied) { keep(stats.input, at - t); pressed.delete(s); }
    }
  }
  // A new trial starts from its own pose: no interpolation across the jump.
  prev = (cur && cur.trial === msg.trial && msg.step > 0) ? cur : msg;
  cur = msg; curAt = at; stats.state = msg;
  pendingDraw.push(at);
  if (pendingDraw.length > 64) pendingDraw.shift();
  panel(msg);
}

function panel(s) {
  el("goal").textContent = s.goal ? s.goal.replace("_", " ") : (stats.setup ? "any goal" : "-");
  const names = stats.setup ? Object.keys(stats.setup.goals) : [];
  const i = names.indexOf(s.goal);
  el("goal").style.color = i >= 0 ? COLORS[i % COLORS.length] : "#e8e8e8";
  el("trial").textContent = `trial ${s.trial}${s.running ? "" : " (press Space)"}`;
  el("clock").textContent = `${(s.step * (stats.setup ? stats.setup.dt : 0.1)).toFixed(1)} s`;
  if (s.running) el("status").textContent = "running";
  const m = s.mind || {};
  el("mind-goal").textContent = m.goal !== undefined ? String(m.goal).replace("_", " ") : "-";
  el("mind-situation").textContent = m.situation !== undefined ? String(m.situation) : "-";
  const post = el("posterior");
  const p = m.posterior || [];
  while (post.children.length > p.length) post.removeChild(post.lastChild);
  while (post.children.length < p.length) {
    const row = document.createElement("div"); row.className = "row";
    const label = document.createElement("span"); const bar = document.createElement("div");
    bar.className = "bar"; row.append(label, bar); post.append(row);
  }
  p.forEach((v, j) => {
    const row = post.children[j];
    row.firstChild.textContent = `s${j}`;
    row.lastChild.style.width = `${Math.round(200 * v)}px`;
  });
}

function lerpAngle(a, b, t) {
  let d = b - a;
  while (d > Math.PI) d -= 2 * Math.PI;
  while (d < -Math.PI) d += 2 * Math.PI;
  return a + d * t;
}

function draw(now) {
  stats.frames += 1;
  if (stats.firstFrameAt === null) stats.firstFrameAt = now;
  stats.lastFrameAt = now;
  const setup = stats.setup;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (setup && cur) {
    const half = setup.arena_half_size, scale = canvas.width / (2 * half);
    const X = (x) => (x + half) * scale, Y = (y) => (half - y) * scale;
    ctx.strokeStyle = "#555"; ctx.strokeRect(1, 1, canvas.width - 2, canvas.height - 2);
    Object.entries(setup.goals).forEach(([name, [gx, gy]], i) => {
      ctx.beginPath(); ctx.arc(X(gx), Y(gy), setup.goal_radius * scale, 0, 2 * Math.PI);
      ctx.fillStyle = COLORS[i % COLORS.length] + (name === cur.goal ? "cc" : "55"); ctx.fill();
      if (cur.mind && cur.mind.goal === name) {
        ctx.lineWidth = 3; ctx.strokeStyle = "#ffffff"; ctx.stroke(); ctx.lineWidth = 1;
      }
      ctx.fillStyle = "#e8e8e8"; ctx.font = "13px system-ui";
      ctx.fillText(name.replace("_", " "), X(gx) - 24, Y(gy) - setup.goal_radius * scale - 6);
    });
    const t = Math.min(1, (now - curAt) / (1000 * setup.dt));
    const [x0, y0, h0] = prev.cart, [x1, y1, h1] = cur.cart;
    const x = x0 + (x1 - x0) * t, y = y0 + (y1 - y0) * t, h = lerpAngle(h0, h1, t);
    ctx.save(); ctx.translate(X(x), Y(y)); ctx.rotate(-h);
    ctx.fillStyle = "#d9d9d9"; ctx.fillRect(-0.5 * scale, -0.3 * scale, scale, 0.6 * scale);
    ctx.save(); ctx.translate(0.45 * scale, 0); ctx.rotate(-cur.steer);
    ctx.fillStyle = "#333"; ctx.fillRect(-0.12 * scale, -0.05 * scale, 0.24 * scale, 0.1 * scale);
    ctx.restore();
    ctx.fillStyle = "#e05d5d"; ctx.fillRect(0.3 * scale, -0.05 * scale, 0.2 * scale, 0.1 * scale);
    ctx.restore();
  }
  const done = performance.now();
  for (const at of pendingDraw) keep(stats.frame, done - at);
  pendingDraw = [];
  requestAnimationFrame(draw);
}

function keyEvent(ev, down) {
  if (ev.code === "Space" && down) { send({ type: "start" }); ev.preventDefault(); return; }
  const key = KEYMAP[ev.code];
  if (!key) return;
  ev.preventDefault();
  if (ev.repeat || held.has(ev.code) === down) return; // held keys send their changes only
  if (down) held.add(ev.code); else held.delete(ev.code);
  seq += 1;
  pressed.set(seq, ev.timeStamp);
  if (pressed.size > 64) pressed.delete(pressed.keys().next().value);
  send({ type: "key", key, down, seq });
}
window.addEventListener("keydown", (ev) => keyEvent(ev, true));
window.addEventListener("keyup", (ev) => keyEvent(ev, false));
window.addEventListener("blur", () => { // keys released while the window is away
  for (const code of held) send({ type: "key", key: KEYMAP[code], down: false, seq: ++seq });
  held.clear();
});

let lastStick = "";
function pollGamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  const pad = pads && Array.from(pads).find((p) => p);
  if (pad && pad.axes.length >= 2) {
    const q = (v) => Math.max(-1, Math.min(1, Math.round(v * 20) / 20));
    const steer = q(-pad.axes[0]), push = q(-pad.axes[1]);
    const key = `${steer},${push}`;
    if (key !== lastStick) { lastStick = key; send({ type: "stick", steer, push, seq: ++seq }); }
  }
  requestAnimationFrame(pollGamepad);
}

connect();
requestAnimationFrame(draw);
requestAnimationFrame(pollGamepad);
