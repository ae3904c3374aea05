// The play page: draws the state the server sends and sends every key press (the server decides what it means).
"use strict";
const tg = (window.teamgail = { state: null, replies: 0, busy: null, socket: null });
const $ = (id) => document.getElementById(id);
const NO_SCROLL = new Set(["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight", " "]);

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  tg.socket = ws;
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "busy") {
      tg.busy = m.message;
      showMessage(m.message, true);
      return;
    }
    tg.state = m;
    tg.replies += 1;
    render(m);
  };
  ws.onclose = (ev) => {
    if (ev.code === 4409 || tg.busy) return;
    showMessage("connection to the server lost; retrying…", true);
    setTimeout(connect, 1000);
  };
}

function showMessage(text, error) {
  $("message").textContent = text;
  $("message").className = error ? "error" : "";
}

function unitLabel(a) {
  return a.class[0].toUpperCase() + a.id.split("_").pop();
}

function cell(cls, text) {
  const d = document.createElement("div");
  d.className = "cell " + cls;
  if (text) d.textContent = text;
  return d;
}

function unit(a, s) {
  const u = document.createElement("span");
  u.className = "unit " + a.class + (s.played.includes(a.id) ? " played" : "") + (a.id === s.turn ? " turn" : "");
  u.textContent = unitLabel(a);
  u.title = a.id;
  u.dataset.agent = a.id;
  return u;
}

function drawTeam(s) {
  const g = $("team-grid");
  g.replaceChildren();
  g.style.gridTemplateColumns = `repeat(${s.size}, 48px)`;
  const key = (x, y) => `${x},${y}`;
  const seen = new Set(s.team.seen.map(([x, y]) => key(x, y)));
  const explored = new Set(s.team.explored.map(([x, y]) => key(x, y)));
  const targets = {};
  for (const [name, cells] of Object.entries(s.team.targets)) for (const [x, y] of cells) targets[key(x, y)] = name;
  for (let y = 0; y < s.size; y++) {
    for (let x = 0; x < s.size; x++) {
      const k = key(x, y);
      let cls = seen.has(k) ? "seen" : explored.has(k) ? "explored" : "fog";
      if (targets[k]) cls += " target-" + targets[k];
      const c = cell(cls, "");
      c.dataset.x = x;
      c.dataset.y = y;
      if (targets[k]) {
        c.title = targets[k];
        c.appendChild(document.createElement("small")).textContent = targets[k];
      }
      for (const a of s.team.agents) if (a.x === x && a.y === y) c.appendChild(unit(a, s));
      g.appendChild(c);
    }
  }
}

function drawAgent(s) {
  const a = s.agent;
  $("agent-id").textContent = a.id + (a.blind ? " (blind)" : ` (vision ${a.vision})`);
  $("agent-pos").textContent = `position (${a.x}, ${a.y})` + (a.blind ? ": a blind agent observes nothing else." : "");
  $("agent-obs").textContent = "[" + a.obs.join(", ") + "]";
  const w = $("agent-window");
  w.replaceChildren();
  w.classList.toggle("hidden", a.blind);
  if (!a.blind) {
    const side = 2 * a.vision + 1;
    w.style.gridTemplateColumns = `repeat(${side}, 48px)`;
    for (const c of a.window) {
      const target = c.seen.find((n) => !["predator", "capture", "perception", "action"].includes(n));
      const d = cell(c.inside ? "seen" + (target ? " target-" + target : "") : "outside", "");
      const units = c.seen.filter((n) => n !== target);
      d.textContent = units.map((n) => n[0].toUpperCase()).join(" ");
      d.title = c.inside ? `(${c.x}, ${c.y}): ${c.seen.join(", ") || "empty"}` : "outside the grid";
      w.appendChild(d);
    }
  }
  $("reports-box").classList.toggle("hidden", !a.blind);
  const r = $("reports");
  r.replaceChildren();
  for (const line of s.reports) {
    const li = document.createElement("li");
    li.textContent = line;
    r.appendChild(li);
  }
  if (a.blind && !s.reports.length) r.appendChild(document.createElement("li")).textContent = "nothing seen yet";
}

function drawControls(s) {
  const t = $("controls");
  t.replaceChildren();
  for (const c of s.controls) {
    const row = t.insertRow();
    const keys = row.insertCell();
    for (const k of c.keys) keys.appendChild(document.createElement("kbd")).textContent = k;
    row.insertCell().textContent = c.name;
  }
}

function render(s) {
  $("env").textContent = s.env;
  $("turn").textContent = s.turn + (s.played.length > 1 ? ` (${s.chosen.length + 1} of ${s.played.length})` : "");
  $("step").textContent = s.step;
  $("max-steps").textContent = s.max_steps;
  $("episode").textContent = s.episode;
  $("saved").textContent = s.episodes_saved;
  $("score").textContent = s.score.toFixed(2);
  $("team-panel").classList.toggle("hidden", s.view !== "team");
  if (s.view === "team") drawTeam(s);
  drawAgent(s);
  drawControls(s);
  showMessage(s.message, s.message.startsWith("episode not saved"));
}

document.addEventListener("keydown", (ev) => {
  if (ev.ctrlKey || ev.metaKey || ev.altKey || ev.repeat) return; // browser shortcuts and held keys
  if (NO_SCROLL.has(ev.key)) ev.preventDefault();
  if (tg.socket && tg.socket.readyState === WebSocket.OPEN) tg.socket.send(JSON.stringify({ key: ev.key }));
});

connect();
