// The TALON live pose viewer: streams picked frames through WS /v1/stream and draws each answer.
// Plain JS, no build step, nothing fetched but this service's own routes. Conventions as the API's: pixels
// follow OpenCV, pose is body -> camera with q = (x, y, z, w). The page's state is window.talonViewer (the
// server's answers, what was drawn and plotted), which the browser test reads.
"use strict";

const state = { poses: [], drawn: [], plot: { t: [], angle: [] }, done: false, error: null, running: false };
window.talonViewer = state;

const $ = (id) => document.getElementById(id);
const base = location.pathname.replace(/\/ui\/?$/, "");
const KEYPOINT = "#00ff66";
const BOX = "#ff00ff";

function setStatus(text) { $("status").textContent = text; }

// 3x3 rotation (row-major) from q = (x, y, z, w).
function rotation(q) {
  const [x, y, z, w] = q;
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
  ];
}

// OpenCV's pinhole + (k1, k2, p1, p2, k3) projection of body points with pose (q, t).
function project(points, q, t, camera) {
  const R = rotation(q), K = camera.K;
  const [k1, k2, p1, p2, k3] = [0, 1, 2, 3, 4].map((i) => (camera.dist || [])[i] || 0);
  return points.map((p) => {
    const c = [0, 1, 2].map((i) => R[i][0] * p[0] + R[i][1] * p[1] + R[i][2] * p[2] + t[i]);
    const x = c[0] / c[2], y = c[1] / c[2], r2 = x * x + y * y;
    const radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
    const xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x);
    const yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
    return [K[0][0] * xd + K[0][1] * yd + K[0][2], K[1][1] * yd + K[1][2]];
  });
}

// The keypoint model's axis-aligned 3D box: corners in binary order and its 12 edges.
function boxOf(points) {
  const lo = [0, 1, 2].map((a) => Math.min(...points.map((p) => p[a])));
  const hi = [0, 1, 2].map((a) => Math.max(...points.map((p) => p[a])));
  const corners = [];
  for (let i = 0; i < 8; i++) corners.push([0, 1, 2].map((a) => ((i >> (2 - a)) & 1 ? hi[a] : lo[a])));
  const edges = [];
  for (let i = 0; i < 8; i++) for (let j = i + 1; j < 8; j++) if ([1, 2, 4].includes(i ^ j)) edges.push([i, j]);
  return { corners, edges };
}

function drawFrame(bitmap, answer, box, camera) {
  const canvas = $("frame"), ctx = canvas.getContext("2d");
  canvas.width = camera.width; canvas.height = camera.height;
  ctx.drawImage(bitmap, 0, 0);
  const drawn = { index: answer.index, keypoints: [], box: [] };
  if (answer.pnp_ok) {
    const uv = project(box.corners, answer.q, answer.t, camera);
    ctx.strokeStyle = BOX; ctx.lineWidth = 2;
    for (const [i, j] of box.edges) {
      ctx.beginPath(); ctx.moveTo(uv[i][0] + 0.5, uv[i][1] + 0.5); ctx.lineTo(uv[j][0] + 0.5, uv[j][1] + 0.5);
      ctx.stroke();
    }
    drawn.box = uv;
  }
  ctx.fillStyle = KEYPOINT;
  for (const [u, v] of answer.keypoints) {
    ctx.beginPath(); ctx.arc(u + 0.5, v + 0.5, 4, 0, 2 * Math.PI); ctx.fill();  // pixel centres at integers
    drawn.keypoints.push([u, v]);
  }
  state.drawn.push(drawn);
}

function plot(canvasId, series, colours) {
  const canvas = $(canvasId), ctx = canvas.getContext("2d"), w = canvas.width, h = canvas.height, pad = 30;
  ctx.clearRect(0, 0, w, h);
  const values = series.flat().filter(Number.isFinite);
  if (!values.length) return;
  let lo = Math.min(...values), hi = Math.max(...values);
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const n = Math.max(2, series[0].length);
  const x = (i) => pad + (i / (n - 1)) * (w - 2 * pad), y = (v) => h - pad - ((v - lo) / (hi - lo)) * (h - 2 * pad);
  ctx.strokeStyle = "#888"; ctx.strokeRect(pad, pad, w - 2 * pad, h - 2 * pad);
  ctx.fillStyle = "#444"; ctx.fillText(hi.toPrecision(4), 2, pad); ctx.fillText(lo.toPrecision(4), 2, h - pad);
  series.forEach((s, k) => {
    ctx.strokeStyle = colours[k]; ctx.beginPath();
    let started = false;
    s.forEach((v, i) => {
      if (!Number.isFinite(v)) { started = false; return; }
      if (started) ctx.lineTo(x(i), y(v)); else { ctx.moveTo(x(i), y(v)); started = true; }
    });
    ctx.stroke();
  });
}

function record(answer) {
  state.poses.push(answer);
  const ok = answer.pnp_ok;
  state.plot.t.push(ok ? answer.t.slice() : [NaN, NaN, NaN]);
  state.plot.angle.push(ok ? (2 * Math.acos(Math.min(1, Math.abs(answer.q[3]))) * 180) / Math.PI : NaN);
  plot("translation", [0, 1, 2].map((a) => state.plot.t.map((t) => t[a])), ["#d62728", "#2ca02c", "#1f77b4"]);
  plot("rotation", [state.plot.angle], ["#9467bd"]);
}

function nextMessage(ws) {
  return new Promise((resolve, reject) => {
    ws.onmessage = (event) => resolve(JSON.parse(event.data));
    ws.onclose = (event) => reject(new Error(`stream closed (${event.code}): ${event.reason}`));
  });
}

async function run() {
  const files = [...$("folder").files, ...$("files").files]
    .filter((f) => /\.(png|jpe?g)$/i.test(f.name)).sort((a, b) => (a.name < b.name ? -1 : a.name > b.name ? 1 : 0));
  if (!files.length) throw new Error("frames: pick a folder or files of PNG / JPEG frames");
  if (!$("camera").files.length) throw new Error("camera: pick the camera's JSON file");
  const camera = JSON.parse(await $("camera").files[0].text());
  const token = $("token").value;
  const headers = token ? { Authorization: `Bearer ${token}` } : {};
  const info = await fetch(`${base}/v1/model`, { headers });
  if (!info.ok) throw new Error(`/v1/model: HTTP ${info.status}`);
  const box = boxOf((await info.json()).keypoints.points_3d);
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss:" : "ws:"}//${location.host}${base}/v1/stream`);
  ws.binaryType = "arraybuffer";
  await new Promise((resolve, reject) => { ws.onopen = resolve; ws.onerror = () => reject(new Error("stream: cannot connect")); });
  const opened = nextMessage(ws);
  ws.send(JSON.stringify({ camera, token: token || null, options: { cache: $("cache").checked } }));
  const ready = await opened;
  const fps = Number($("fps").value) || 0;
  const start = performance.now();
  for (let i = 0; i < files.length && state.running; i++) {
    if (fps > 0) await new Promise((r) => setTimeout(r, Math.max(0, start + (1000 * i) / fps - performance.now())));
    const answered = nextMessage(ws);
    ws.send(await files[i].arrayBuffer());
    const answer = await answered;
    if (answer.type === "error") { setStatus(`${files[i].name}: ${answer.error}`); continue; }
    drawFrame(await createImageBitmap(files[i]), answer, box, camera);
    record(answer);
    setStatus(`session ${ready.session}: frame ${answer.index + 1} of ${files.length} (${files[i].name}), ` +
              `crop ${answer.crop_source}, pnp ${answer.pnp_ok ? "ok" : "failed"}, ` +
              `${answer.timings_ms.model.toFixed(1)} ms in the model`);
  }
  ws.onclose = null;
  ws.close();
}

$("start").onclick = async () => {
  Object.assign(state, { poses: [], drawn: [], plot: { t: [], angle: [] }, done: false, error: null, running: true });
  $("start").disabled = true; $("stop").disabled = false;
  try { await run(); } catch (err) { state.error = err.message; setStatus(err.message); }
  state.running = false; state.done = true;
  $("start").disabled = false; $("stop").disabled = true;
};
$("stop").onclick = () => { state.running = false; };
