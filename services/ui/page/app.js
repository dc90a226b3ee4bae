// The page of sg-ui: both live views, jog, a wire-frame per image whose corners are
// dragged onto a face, an edge picked in the left image, Grasp. Image coordinates
// follow OpenCV's convention (pixel centres at integers): a pointer at CSS offset
// (ox, oy) on a 640 x 480 canvas is at image (ox - 0.5, oy - 0.5).
"use strict";

const sg = {
  role: null,
  frames: [0, 0],
  outlines: [null, null], // [[x, y] x 4] per image
  shape: "box", // or "circle": the 4 points are the ends of two conjugate diameters
  edge: null,
  residuals: null,
  refined: false,
  state: null,
  messages: [],
  actions: 0,
  // The number of the newest check or grasp sent: answers to older ones are stale.
  request: 0,
  dragging: false,
  sentSpec: null,
};
window.sg = sg;

const canvases = [document.getElementById("view-left"), document.getElementById("view-right")];
const ctx = canvases.map((c) => c.getContext("2d"));
const images = [null, null];
let edgeMode = false;

const q = new URLSearchParams(location.search);
const wsUrl = `ws://${location.host}/ws${q.has("token") ? "?token=" + encodeURIComponent(q.get("token")) : ""}`;
const ws = new WebSocket(wsUrl);
ws.binaryType = "arraybuffer";
// For the console and the browser test: send a message as typed, unchecked.
sg.raw = (text) => ws.send(text);

function log(text, cls) {
  const d = document.createElement("div");
  d.textContent = text;
  if (cls) d.className = cls;
  const l = document.getElementById("log");
  l.appendChild(d);
  l.scrollTop = l.scrollHeight;
}

function send(m) {
  if (ws.readyState !== WebSocket.OPEN) return;
  ws.send(JSON.stringify(m));
}

ws.onmessage = async (ev) => {
  if (ev.data instanceof ArrayBuffer) {
    const b = new Uint8Array(ev.data);
    const cam = b[0];
    const blob = new Blob([b.subarray(9)], { type: "image/jpeg" });
    images[cam] = await createImageBitmap(blob);
    sg.frames[cam] += 1;
    draw(cam);
    return;
  }
  const m = JSON.parse(ev.data);
  sg.messages.push(m);
  if (sg.messages.length > 200) sg.messages.shift();
  switch (m.type) {
    case "hello":
      sg.role = m.role;
      document.getElementById("role").textContent =
        m.role === "control" ? "this page controls the arm" : "view only: another page controls the arm";
      break;
    case "state":
      sg.state = m;
      showState(m);
      break;
    case "face":
      // An answer to a request since replaced, or one arriving mid-drag, would undo
      // what the user has just done.
      // A published grasp is noted whatever came after it: the arm acts on it.
      if (m.published) {
        sg.sentSpec = m.seq;
        log(`grasp spec ${m.seq} sent`);
      }
      if (m.id !== sg.request || sg.dragging) break;
      sg.residuals = m.radius_mm != null ? null : m.residual_px;
      sg.refined = true;
      sg.outlines = [m.left, m.right];
      document.getElementById("face").textContent =
        `midpoint [${m.midpoint_m.map((v) => v.toFixed(3)).join(", ")}] m, normal [${m.normal
          .map((v) => v.toFixed(3))
          .join(", ")}] (${m.normal_source}; fitted ${m.fitted_normal_deg_off.toFixed(1)}° off), fit ${m.fit_rms_mm.toFixed(2)} mm` +
        (m.radius_mm != null ? `, radius ${m.radius_mm.toFixed(1)} mm (any closing line)` : "") +
        (m.published ? " — sent to the servo, waiting for it to take it" : "");
      document.getElementById("residuals").textContent =
        m.radius_mm != null ? "– (a round face's rim has no corners)" : m.residual_px.map((r) => r.toFixed(2)).join("  ");
      if (!m.published) log("outline checked");
      draw(0);
      draw(1);
      break;
    case "proposed":
      sg.outlines[1] = m.corners;
      sg.refined = false;
      log("right outline proposed along the epipolar lines");
      draw(1);
      break;
    case "jogged":
      log(`head to [${m.joints_deg.map((v) => v.toFixed(1)).join(", ")}] deg${m.clamped ? " (at a limit)" : ""}`);
      break;
    case "cancelled":
      sg.sentSpec = null;
      log("grasp cancelled: the arm holds");
      break;
    case "error":
      log(m.message, "err");
      break;
  }
};
ws.onclose = () => log("connection closed", "err");

function showState(s) {
  document.getElementById("phase").textContent =
    (s.phase ?? "–") +
    (sg.sentSpec != null ? (s.spec_seq === sg.sentSpec + 1 ? " (acting on the spec sent)" : " (the spec sent is not taken: see the servo's log)") : "");
  document.getElementById("outcome").textContent = s.outcome ?? "–";
  document.getElementById("joints").textContent = s.joints_deg
    ? s.joints_deg.map((v) => v.toFixed(2)).join(", ") + (s.head_moving ? " (moving)" : "")
    : "–";
  document.getElementById("error").textContent =
    s.position_error_mm != null ? `${s.position_error_mm.toFixed(1)} mm, ${(s.theta_deg ?? NaN).toFixed(2)}°` : "–";
  document.getElementById("arm").textContent =
    `${s.arm_moving ? "moving" : "still"}, gripper ${s.gripper_width_mm != null ? s.gripper_width_mm.toFixed(1) + " mm" : "–"}`;
  if (s.graph) {
    document.getElementById("graph").textContent = s.graph.flows.join("\n");
    document.getElementById("processes").textContent = s.graph.processes
      .map((p) => `${p.name} (pid ${p.pid ?? "?"}, ${p.alive ? "alive" : "dead"}${p.restarts ? ", restarted " + p.restarts + "x" : ""})`)
      .join("  ");
  }
  document.getElementById("latency").textContent =
    `${s.frame_age_ms != null ? s.frame_age_ms.toFixed(0) : "–"} ms, ${s.views_per_s.toFixed(1)} views/s`;
  draw(0);
  draw(1);
}

function draw(k) {
  const c = ctx[k];
  if (images[k]) c.drawImage(images[k], 0, 0);
  else {
    c.fillStyle = "#000";
    c.fillRect(0, 0, 640, 480);
  }
  const px = (p) => [p[0] + 0.5, p[1] + 0.5];
  const hand = sg.state && sg.state.hand_px;
  if (hand) {
    const [a, b] = hand[k].map(px);
    c.strokeStyle = "#5ad1ff";
    c.lineWidth = 2;
    c.beginPath();
    c.moveTo(a[0], a[1]);
    c.lineTo(b[0], b[1]);
    c.stroke();
  }
  const o = sg.outlines[k];
  if (!o) return;
  c.lineWidth = 1.5;
  c.strokeStyle = sg.refined ? "#7dff7d" : "#ffe25a";
  c.beginPath();
  if (sg.shape === "circle") {
    // centre + u cos t + v sin t through the handles.
    const m = [0, 1].map((a) => (o[0][a] + o[1][a] + o[2][a] + o[3][a]) / 4);
    const u = [0, 1].map((a) => (o[0][a] - o[2][a]) / 2), v = [0, 1].map((a) => (o[1][a] - o[3][a]) / 2);
    for (let s = 0; s <= 64; s++) {
      const t = (s / 64) * 2 * Math.PI;
      const [x, y] = px([m[0] + u[0] * Math.cos(t) + v[0] * Math.sin(t), m[1] + u[1] * Math.cos(t) + v[1] * Math.sin(t)]);
      if (s === 0) c.moveTo(x, y);
      else c.lineTo(x, y);
    }
  } else {
    o.forEach((p, i) => {
      const [x, y] = px(p);
      if (i === 0) c.moveTo(x, y);
      else c.lineTo(x, y);
    });
    c.closePath();
  }
  c.stroke();
  if (sg.edge != null && sg.shape === "box") {
    const [a, b] = [o[sg.edge], o[(sg.edge + 1) % o.length]].map(px);
    c.strokeStyle = "#ff9d2e";
    c.lineWidth = 4;
    c.beginPath();
    c.moveTo(a[0], a[1]);
    c.lineTo(b[0], b[1]);
    c.stroke();
  }
  c.font = "11px monospace";
  o.forEach((p, i) => {
    const [x, y] = px(p);
    c.fillStyle = "#ffe25a";
    c.beginPath();
    c.arc(x, y, 3, 0, 2 * Math.PI);
    c.fill();
    const r = sg.residuals ? ` ${sg.residuals[i].toFixed(1)}px` : "";
    c.fillStyle = "#fff";
    c.fillText(`${i}${r}`, x + 5, y - 5);
  });
}

// Wire-frame interaction: drag a corner (reshape), drag inside (move), wheel (scale).
function imagePoint(ev) {
  return [ev.offsetX - 0.5, ev.offsetY - 0.5];
}
function inside(o, p) {
  let n = false;
  for (let i = 0, j = o.length - 1; i < o.length; j = i++) {
    const [xi, yi] = o[i], [xj, yj] = o[j];
    if (yi > p[1] !== yj > p[1] && p[0] < ((xj - xi) * (p[1] - yi)) / (yj - yi) + xi) n = !n;
  }
  return n;
}
function nearestEdge(o, p) {
  let best = null, bd = 10;
  for (let i = 0; i < o.length; i++) {
    const a = o[i], b = o[(i + 1) % o.length];
    const dx = b[0] - a[0], dy = b[1] - a[1];
    const t = Math.max(0, Math.min(1, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)));
    const d = Math.hypot(a[0] + t * dx - p[0], a[1] + t * dy - p[1]);
    if (d < bd) [best, bd] = [i, d];
  }
  return best;
}

let drag = null;
canvases.forEach((cv, k) => {
  cv.addEventListener("pointerdown", (ev) => {
    const o = sg.outlines[k];
    if (!o) return;
    const p = imagePoint(ev);
    if (edgeMode) {
      const e = nearestEdge(o, p);
      if (e != null) {
        sg.edge = e;
        sg.actions += 1;
        edgeMode = false;
        document.getElementById("edge").classList.remove("on");
        log(`edge ${e} picked: the fingers close across it`);
        draw(0);
        draw(1);
      }
      return;
    }
    let best = -1, bd = 12;
    o.forEach((c, i) => {
      const d = Math.hypot(c[0] - p[0], c[1] - p[1]);
      if (d < bd) [best, bd] = [i, d];
    });
    if (best >= 0) drag = { k, corner: best, from: p };
    else if (inside(o, p)) drag = { k, corner: null, from: p };
    if (drag) {
      sg.dragging = true;
      cv.setPointerCapture(ev.pointerId);
    }
  });
  cv.addEventListener("pointermove", (ev) => {
    if (!drag || drag.k !== k) return;
    const p = imagePoint(ev);
    const o = sg.outlines[k];
    if (drag.corner != null) o[drag.corner] = p;
    else {
      const d = [p[0] - drag.from[0], p[1] - drag.from[1]];
      o.forEach((c) => { c[0] += d[0]; c[1] += d[1]; });
      drag.from = p;
    }
    sg.refined = false;
    sg.residuals = null;
    draw(k);
  });
  cv.addEventListener("pointerup", () => {
    if (!drag || drag.k !== k) return;
    drag = null;
    sg.dragging = false;
    sg.actions += 1;
    if (sg.outlines[0] && sg.outlines[1]) check();
  });
  cv.addEventListener("wheel", (ev) => {
    const o = sg.outlines[k];
    if (!o) return;
    ev.preventDefault();
    const s = ev.deltaY < 0 ? 1.05 : 1 / 1.05;
    const cx = o.reduce((a, c) => a + c[0], 0) / o.length, cy = o.reduce((a, c) => a + c[1], 0) / o.length;
    o.forEach((c) => { c[0] = cx + (c[0] - cx) * s; c[1] = cy + (c[1] - cy) * s; });
    sg.refined = false;
    draw(k);
  });
});

function outlineMessage(type) {
  sg.request += 1;
  return { type, id: sg.request, shape: sg.shape, left: sg.outlines[0], right: sg.outlines[1], edge: sg.edge ?? 0 };
}
function check() {
  if (!(sg.outlines[0] && sg.outlines[1])) return;
  sg.refined = false;
  send(outlineMessage("check"));
}

// A fresh wire-frame of `shape` in both images (the right one shifted by a typical
// disparity), nothing picked or checked yet.
function place(shape, outlines) {
  sg.actions += 1;
  sg.shape = shape;
  sg.outlines = outlines;
  sg.edge = null;
  sg.refined = false;
  sg.residuals = null;
  draw(0);
  draw(1);
}
document.getElementById("circle").onclick = () =>
  place("circle", [
    [[350, 240], [320, 225], [290, 240], [320, 255]],
    [[310, 240], [280, 225], [250, 240], [280, 255]],
  ]);
document.getElementById("box").onclick = () =>
  place("box", [
    [[280, 210], [360, 210], [360, 270], [280, 270]],
    [[240, 210], [320, 210], [320, 270], [240, 270]],
  ]);
document.getElementById("propose").onclick = () => {
  if (!sg.outlines[0]) return log("place the box wire-frame first", "err");
  if (sg.shape !== "box") return log("proposing finds a box's corners; drag the cylinder's handles in both images", "err");
  sg.actions += 1;
  send({ type: "propose", from: "left", corners: sg.outlines[0] });
};
document.getElementById("edge").onclick = (ev) => {
  edgeMode = !edgeMode;
  ev.target.classList.toggle("on", edgeMode);
};
document.getElementById("check").onclick = () => { sg.actions += 1; check(); };
document.getElementById("grasp").onclick = () => {
  if (!(sg.outlines[0] && sg.outlines[1])) return log("outline the face in both images first", "err");
  if (sg.edge == null && sg.shape === "box") return log("pick the edge the fingers close across first", "err");
  sg.actions += 1;
  send(outlineMessage("grasp"));
};
document.getElementById("cancel").onclick = () => { sg.actions += 1; send({ type: "cancel" }); };
document.querySelectorAll(".jog").forEach((j) =>
  j.querySelectorAll("button").forEach((b) =>
    (b.onclick = () => {
      sg.actions += 1;
      send({
        type: "jog",
        camera: j.dataset.camera,
        pan_steps: Number(b.dataset.pan ?? 0),
        tilt_steps: Number(b.dataset.tilt ?? 0),
      });
    })
  )
);
