// mhtrack dashboard: polls /api/state, shows the health (a red bar whenever the positions must not
// be trusted), draws the camera views with the projected boxes, the top view of the floor, the
// tables, and sends start / stop / standby through /api/command with the token, typed into its
// field or got through the login link that serve prints (/?login=NONCE).
"use strict";

const POLL_MS = 200;
const SVG_NS = "http://www.w3.org/2000/svg";
const $ = (id) => document.getElementById(id);
let requestId = 1;

// The same colour for a target everywhere: hues spread by the golden angle.
function targetColour(id) {
  return `hsl(${(id * 137.508) % 360}, 80%, 50%)`;
}

function svg(tag, attrs, parent) {
  const el = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  if (parent) parent.appendChild(el);
  return el;
}

function fmt(v, digits = 2) {
  return typeof v === "number" ? v.toFixed(digits) : "–";
}

function cameraCard(name) {
  let card = $(`cam-${name}`);
  if (card) return card;
  card = document.createElement("figure");
  card.id = `cam-${name}`;
  card.className = "camera";
  card.innerHTML = `<figcaption><b></b> <span class="light"></span></figcaption>
    <div class="frame"><img class="view" alt=""><svg class="overlay" preserveAspectRatio="none"></svg></div>
    <div class="stages"></div>`;
  card.querySelector("b").textContent = name;
  card.querySelector("img").alt = `camera ${name}`;
  $("cameras").appendChild(card);
  return card;
}

// Reload an image only when the previous load finished, so that slow links do not pile up requests.
function refreshImage(img, key, frame) {
  if (img.dataset.loading === "1" || img.dataset.frame === String(frame)) return;
  img.dataset.loading = "1";
  img.onload = img.onerror = () => { img.dataset.loading = "0"; };
  img.dataset.frame = String(frame);
  img.src = `/api/image?key=${encodeURIComponent(key)}&f=${frame}`;
}

function drawCameras(data) {
  const snap = data.snapshot;
  const cams = data.state.cameras;
  for (const name of cams) {
    const card = cameraCard(name);
    card.querySelector(".light").textContent = `lighting: ${snap.lighting[name] || "–"}`;
    const size = data.images[name] || [640, 480];
    const overlay = card.querySelector(".overlay");
    overlay.setAttribute("viewBox", `0 0 ${size[0]} ${size[1]}`);
    overlay.replaceChildren();
    const img = card.querySelector("img.view");
    if (data.images[name]) {
      img.hidden = false;
      refreshImage(img, name, snap.frame);
    } else {
      img.hidden = true;
      card.querySelector(".frame").style.aspectRatio = `${size[0]} / ${size[1]}`;
    }
    for (const t of snap.targets) {
      const r = t.regions[name];
      if (!r) continue;
      const colour = targetColour(t.id);
      svg("rect", {x: r[0], y: r[1], width: r[2] - r[0], height: r[3] - r[1], stroke: colour, fill: "none",
                   "stroke-width": Math.max(2, size[0] / 200), class: "box", "data-id": t.id,
                   "stroke-dasharray": t.views.includes(name) ? "" : "6 4"}, overlay);
      const label = svg("text", {x: r[0] + 2, y: Math.max(r[1] - 4, 12), fill: colour, class: "box-label",
                                 "font-size": Math.max(12, size[0] / 40)}, overlay);
      label.textContent = t.id;
    }
    const stages = card.querySelector(".stages");
    for (const key of Object.keys(data.images).filter((k) => k.startsWith(`${name}:`))) {
      const stage = key.slice(name.length + 1);
      let fig = stages.querySelector(`[data-stage="${stage}"]`);
      if (!fig) {
        fig = document.createElement("figure");
        fig.dataset.stage = stage;
        fig.className = "stage";
        fig.innerHTML = `<img alt=""><figcaption></figcaption>`;
        fig.querySelector("figcaption").textContent = stage;
        fig.querySelector("img").alt = `${name} ${stage}`;
        stages.appendChild(fig);
      }
      refreshImage(fig.querySelector("img"), key, snap.frame);
    }
  }
}

function drawTopView(data) {
  const view = $("topview");
  view.replaceChildren();
  // the areas come from the rig; without them (a replay of an old recording) the view spans the
  // targets and zones
  const hasAreas = data.areas.tracking.length === 4;
  let [x0, y0, x1, y1] = hasAreas ? data.areas.tracking : [Infinity, Infinity, -Infinity, -Infinity];
  for (const t of data.snapshot.targets) {
    x0 = Math.min(x0, t.position[0]); x1 = Math.max(x1, t.position[0]);
    y0 = Math.min(y0, t.position[1]); y1 = Math.max(y1, t.position[1]);
  }
  if (!Number.isFinite(x0)) [x0, y0, x1, y1] = [0, 0, 1, 1];
  for (const z of data.zones) for (const [x, y] of z.polygon) {
    x0 = Math.min(x0, x - z.safety_distance); x1 = Math.max(x1, x + z.safety_distance);
    y0 = Math.min(y0, y - z.safety_distance); y1 = Math.max(y1, y + z.safety_distance);
  }
  const margin = 0.5;
  x0 -= margin; y0 -= margin; x1 += margin; y1 += margin;
  const scale = 400 / Math.max(x1 - x0, y1 - y0);
  const X = (x) => (x - x0) * scale;
  const Y = (y) => (y1 - y) * scale;  // floor y points up on the screen
  const rect = (a, cls) => svg("rect", {x: X(a[0]), y: Y(a[3]), width: (a[2] - a[0]) * scale,
                                        height: (a[3] - a[1]) * scale, class: cls}, view);
  if (hasAreas) {
    rect(data.areas.tracking, "tracking-area");
    rect(data.areas.detection, "detection-area");
  }
  const intruded = new Set(data.intruding.map((i) => i.zone));
  for (const z of data.zones) {
    const points = z.polygon.map(([x, y]) => `${X(x)},${Y(y)}`).join(" ");
    if (z.safety_distance > 0) {
      // the safety band: the polygon's outline widened by the safety distance on each side
      svg("polygon", {points, class: "safety-band", "stroke-width": 2 * z.safety_distance * scale}, view);
    }
    svg("polygon", {points, class: intruded.has(z.name) ? "zone intruded" : "zone", "data-zone": z.name}, view);
    const [lx, ly] = z.polygon[0];
    svg("text", {x: X(lx) + 3, y: Y(ly) - 3, class: "zone-label"}, view).textContent = z.name;
  }
  for (const t of data.snapshot.targets) {
    const colour = targetColour(t.id);
    if (t.trajectory.length > 1) {
      svg("polyline", {points: t.trajectory.map(([x, y]) => `${X(x)},${Y(y)}`).join(" "), stroke: colour,
                       class: "trajectory"}, view);
    }
    const [x, y] = t.position;
    svg("circle", {cx: X(x), cy: Y(y), r: 6, fill: colour, class: `target ${t.state}`, "data-id": t.id}, view);
    svg("text", {x: X(x) + 8, y: Y(y) - 8, fill: colour, class: "target-label"}, view).textContent = t.id;
  }
}

function drawTables(data) {
  const snap = data.snapshot;
  const rows = snap.targets.map((t) => {
    const tr = document.createElement("tr");
    tr.dataset.id = t.id;
    tr.dataset.x = t.position[0];
    tr.dataset.y = t.position[1];
    const speed = Math.hypot(t.velocity[0], t.velocity[1]);
    const cells = ["", t.id, fmt(t.position[0]), fmt(t.position[1]), fmt(t.position[2]), fmt(speed), t.state,
                   fmt(t.weights[0]), fmt(t.weights[1]), t.views.join(" ")];
    for (const c of cells) tr.appendChild(document.createElement("td")).textContent = c;
    tr.firstChild.innerHTML = `<span class="swatch"></span>`;
    tr.firstChild.firstChild.style.background = targetColour(t.id);
    return tr;
  });
  $("targets").tBodies[0].replaceChildren(...rows);
  const pairs = (obj, digits) => Object.entries(obj).map(([k, v]) => {
    const tr = document.createElement("tr");
    tr.appendChild(document.createElement("th")).textContent = k;
    tr.appendChild(document.createElement("td")).textContent = typeof v === "number" ? fmt(v, digits) : v;
    return tr;
  });
  $("lighting").tBodies[0].replaceChildren(...pairs(snap.lighting));
  $("timings").tBodies[0].replaceChildren(...pairs(snap.timings_ms, 1));
}

// The server's latest events, newest first: those raised between frames (deadline_missed, state
// changes) too, so drawn at every poll.
function drawEvents(data) {
  $("events").replaceChildren(...data.events.slice().reverse().map((e) => {
    const li = document.createElement("li");
    li.className = `event ${e.type}`;
    const rest = Object.entries(e).filter(([k]) => k !== "type" && k !== "frame")
      .map(([k, v]) => `${k}=${JSON.stringify(v)}`).join(" ");
    li.textContent = `#${e.frame} ${e.type} ${rest}`;
    return li;
  }));
}

function drawHeader(data) {
  const s = data.state;
  const badge = $("state");
  badge.textContent = s.state;
  badge.className = `badge ${s.state}`;
  badge.title = s.reason || "";
  $("frame").textContent = s.frame;
  $("fps").textContent = fmt(s.fps, 1);
  $("source-fps").textContent = fmt(s.source_fps, 1);
  $("background").textContent = s.background_update;
}

// Whether the positions may be used, as the server judges it now (its health names stale
// positions too, by its own clock, so the browser's does not matter).
function drawHealth(data) {
  const s = data.state;
  const bar = $("health");
  bar.className = s.health.ok ? "health ok" : "health unhealthy";
  document.body.classList.toggle("unhealthy", !s.health.ok);  // the last positions, greyed out
  bar.textContent = s.health.ok
    ? `ok: frame ${s.frame}, ${fmt(s.age_ms, 0)} ms old, latency ${fmt(s.latency_ms, 0)} ms`
    : `NOT OK, treat the workspace as occupied: ${s.health.problems.join("; ")}`;
}

let lastFrame = null;
async function poll() {
  try {
    const response = await fetch("/api/state", {cache: "no-store"});
    const data = await response.json();
    drawHeader(data);
    drawHealth(data);
    drawEvents(data);
    if (data.snapshot.frame !== lastFrame || data.state.state !== "running") {
      lastFrame = data.snapshot.frame;
      drawCameras(data);
      drawTopView(data);
      drawTables(data);
    }
  } catch (err) {
    $("state").textContent = "disconnected";
    $("state").className = "badge stopped";
    $("health").className = "health unhealthy";
    document.body.classList.add("unhealthy");
    $("health").textContent = "NOT OK, treat the workspace as occupied: no answer from the tracker";
  }
  setTimeout(poll, POLL_MS);
}

// The token stays in sessionStorage: for this tab's reloads, and readable by no other origin.
const tokenField = $("token");
tokenField.value = sessionStorage.getItem("token") || "";
tokenField.addEventListener("input", () => sessionStorage.setItem("token", tokenField.value));

async function login(nonce) {
  history.replaceState(null, "", location.pathname);  // the link works once: no use keeping it
  const message = $("message");
  try {
    const response = await fetch("/api/login", {method: "POST", body: JSON.stringify({login: nonce}),
                                                 headers: {"Content-Type": "application/json"}});
    const answer = await response.json();
    if (answer.ok) {
      tokenField.value = answer.result.token;
      sessionStorage.setItem("token", answer.result.token);
    }
    message.textContent = answer.ok ? "logged in" : `login: ${answer.error.message}`;
    message.className = answer.ok ? "ok" : "error";
  } catch (err) {
    message.textContent = `login: ${err}`;
    message.className = "error";
  }
}

async function command(cmd) {
  const body = {id: requestId++, cmd};
  const token = tokenField.value;
  if (token) body.token = token;
  const message = $("message");
  try {
    const response = await fetch("/api/command", {method: "POST", body: JSON.stringify(body),
                                                   headers: {"Content-Type": "application/json"}});
    const answer = await response.json();
    message.textContent = answer.ok ? `${cmd}: done` : `${cmd}: ${answer.error.message}`;
    message.className = answer.ok ? "ok" : "error";
  } catch (err) {
    message.textContent = `${cmd}: ${err}`;
    message.className = "error";
  }
}

for (const cmd of ["start", "stop", "standby"]) {
  $(`btn-${cmd}`).addEventListener("click", () => command(cmd));
}
const nonce = new URLSearchParams(location.search).get("login");
if (nonce !== null) login(nonce);
poll();
