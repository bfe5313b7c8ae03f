// magfit live: the browser view. Plain JavaScript and a 2-D canvas, no third-party code
// (docs/live-browser.md says why). The server pushes snapshots as Server-Sent Events;
// commands are POSTs that carry the page's token.
"use strict";

(function () {
  const token = document.querySelector('meta[name="magfit-token"]').content;
  const $ = (id) => document.getElementById(id);
  const view = { yaw: -0.7, pitch: 0.35, zoom: 1.0 };
  // What the page has drawn, for the browser test and anyone curious (bounded arrays).
  const stats = { frames: 0, latencies_ms: [], n_points: 0, coverage: 0, seq: null };
  window.magfitLive = stats;
  let config = null;
  let state = null;
  let drawPending = false;
  let lastSampleTime = null;

  // ------------------------------------------------------------------ data
  function decodePoints(packed) {
    if (!packed || !packed.n) return new Float32Array(0);
    const bin = atob(packed.b64);
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    return new Float32Array(bytes.buffer); // little-endian, as every browser platform
  }

  function onSnapshot(event) {
    const snap = JSON.parse(event.data);
    snap.rawPts = decodePoints(snap.raw);
    snap.calPts = decodePoints(snap.calibrated);
    state = snap;
    if (!drawPending) {
      drawPending = true;
      requestAnimationFrame(draw);
    }
  }

  // ------------------------------------------------------------------ 3-D
  function rotate(x, y, z) {
    // yaw about the vertical z axis, then pitch about the screen's horizontal axis
    const cy = Math.cos(view.yaw), sy = Math.sin(view.yaw);
    const cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
    const x1 = cy * x - sy * y, y1 = sy * x + cy * y;
    return [x1, cp * y1 - sp * z, sp * y1 + cp * z]; // [screen x, depth (into screen), up]
  }

  function panel(ctx, x0, w, h, centre, scale) {
    const s = (0.42 * Math.min(w, h) * view.zoom) / scale;
    return (p0, p1, p2) => {
      const r = rotate(p0 - centre[0], p1 - centre[1], p2 - centre[2]);
      return [x0 + w / 2 + s * r[0], h / 2 - s * r[2], r[1]];
    };
  }

  function extent(pts, centre) {
    let m = 0;
    for (let i = 0; i < pts.length; i += 3) {
      const dx = pts[i] - centre[0], dy = pts[i + 1] - centre[1], dz = pts[i + 2] - centre[2];
      const d = dx * dx + dy * dy + dz * dz;
      if (d > m) m = d;
    }
    return Math.sqrt(m) || 1;
  }

  function mean(pts) {
    const c = [0, 0, 0], n = pts.length / 3;
    if (!n) return c;
    for (let i = 0; i < pts.length; i += 3) { c[0] += pts[i]; c[1] += pts[i + 1]; c[2] += pts[i + 2]; }
    return [c[0] / n, c[1] / n, c[2] / n];
  }

  function medianNorm(pts) {
    const n = pts.length / 3;
    if (!n) return 1;
    const r = new Float64Array(n);
    for (let i = 0; i < n; i++) r[i] = Math.hypot(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2]);
    r.sort();
    return r[n >> 1] || 1;
  }

  function drawAxes(ctx, proj, len) {
    const colours = ["#c0262d", "#1a7f37", "#1f5fbf"], names = ["x", "y", "z"];
    const o = proj(0, 0, 0);
    for (let k = 0; k < 3; k++) {
      const e = [0, 0, 0];
      e[k] = len;
      const p = proj(e[0], e[1], e[2]);
      ctx.strokeStyle = ctx.fillStyle = colours[k];
      ctx.beginPath(); ctx.moveTo(o[0], o[1]); ctx.lineTo(p[0], p[1]); ctx.stroke();
      ctx.fillText(names[k], p[0] + 3, p[1] - 3);
    }
  }

  function drawPoints(ctx, proj, pts, colour) {
    ctx.fillStyle = colour;
    for (let i = 0; i < pts.length; i += 3) {
      const p = proj(pts[i], pts[i + 1], pts[i + 2]);
      ctx.fillRect(p[0] - 1, p[1] - 1, 2.5, 2.5);
    }
  }

  // The coverage sphere: the cells of the server's direction grid (its band edges in z and
  // sector edges in longitude), filled by the per-cell counts of the snapshot.
  function sphereCells(proj, radius, counts) {
    const g = config.grid, cells = [];
    for (let i = 0; i < g.n_bands; i++) {
      const za = g.z_edges[i], zb = g.z_edges[i + 1];
      const ra = Math.sqrt(Math.max(0, 1 - za * za)), rb = Math.sqrt(Math.max(0, 1 - zb * zb));
      for (let j = 0; j < g.n_sectors; j++) {
        const la = g.longitude_edges[j], lb = g.longitude_edges[j + 1];
        const corners = [[ra, la, za], [ra, lb, za], [rb, lb, zb], [rb, la, zb]].map((c) =>
          proj(radius * c[0] * Math.cos(c[1]), radius * c[0] * Math.sin(c[1]), radius * c[2]));
        const depth = corners.reduce((a, c) => a + c[2], 0) / 4;
        cells.push({ corners, depth, count: counts ? counts[i * g.n_sectors + j] || 0 : 0 });
      }
    }
    return cells;
  }

  function drawCells(ctx, cells, front) {
    for (const c of cells) {
      if ((c.depth < 0) !== front) continue; // depth < 0: towards the viewer
      ctx.beginPath();
      ctx.moveTo(c.corners[0][0], c.corners[0][1]);
      for (let k = 1; k < 4; k++) ctx.lineTo(c.corners[k][0], c.corners[k][1]);
      ctx.closePath();
      if (c.count > 0) {
        ctx.fillStyle = front ? "rgba(26,127,55,0.30)" : "rgba(26,127,55,0.12)";
        ctx.fill();
      }
      ctx.strokeStyle = front ? "rgba(0,0,0,0.18)" : "rgba(0,0,0,0.06)";
      ctx.stroke();
    }
  }

  function drawView() {
    const canvas = $("view");
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr);
      canvas.height = Math.round(h * dpr);
    }
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    ctx.font = "12px system-ui, sans-serif";
    ctx.lineWidth = 1;
    const half = w / 2;
    ctx.fillStyle = "#777";
    ctx.fillText("raw" + (state ? " (" + state.unit + ")" : ""), 8, 16);
    ctx.fillText("calibrated, coverage sphere", half + 8, 16);
    ctx.strokeStyle = "#eee";
    ctx.beginPath(); ctx.moveTo(half, 0); ctx.lineTo(half, h); ctx.stroke();
    if (!state || !config) return;
    const raw = state.rawPts, cal = state.calPts;
    const c0 = mean(raw), s0 = extent(raw, c0);
    const pRaw = panel(ctx, 0, half, h, c0, s0);
    // orientation triad in the corner: the raw cloud's centre is the offset, not an origin
    const triad = (p0, p1, p2) => {
      const r = rotate(p0, p1, p2);
      return [40 + r[0], h - 40 - r[2], r[1]];
    };
    drawAxes(ctx, triad, 28);
    drawPoints(ctx, pRaw, raw, "rgba(31,95,191,0.75)");
    const radius = medianNorm(cal);
    const pCal = panel(ctx, half, half, h, [0, 0, 0], 1.25 * radius);
    const cells = sphereCells(pCal, radius, state.coverage && state.coverage.cells);
    drawCells(ctx, cells, false);
    drawAxes(ctx, pCal, 1.15 * radius);
    drawPoints(ctx, pCal, cal, "rgba(214,102,0,0.8)");
    drawCells(ctx, cells, true);
  }

  // ------------------------------------------------------------------ side panel
  function num(v, digits) {
    return typeof v === "number" && isFinite(v) ? v.toFixed(digits) : "–";
  }

  function gaugeRows(gauges) {
    const rows = [];
    if (Array.isArray(gauges)) {
      gauges.forEach((g, i) => rows.push([g && g.name !== undefined ? g.name : String(i), g]));
    } else if (gauges && typeof gauges === "object") {
      for (const k of Object.keys(gauges)) rows.push([k, gauges[k]]);
    }
    return rows;
  }

  function gaugeText(g) {
    if (typeof g === "number") return num(g, 2);
    if (g === null || g === undefined) return "–";
    if (typeof g !== "object") return String(g);
    // the engine's gauges are percentages when their key says so (gaps_percent, ...)
    const unit = g.unit || (/_percent$/.test(String(g.key || "")) ? "%" : "");
    let text = typeof g.value === "number" ? num(g.value, 2) : String(g.value ?? "–");
    const lim = g.limit ?? g.target ?? g.threshold;
    if (typeof lim === "number") text += " " + unit + " (limit " + num(lim, 2) + " " + unit + ")";
    else if (unit) text += " " + unit;
    return text;
  }

  function fillGauges(gauges) {
    const table = $("gauges");
    const rows = gaugeRows(gauges);
    table.replaceChildren(...rows.map(([name, g]) => {
      const tr = document.createElement("tr");
      const a = document.createElement("td"), b = document.createElement("td");
      a.textContent = String(name);
      b.textContent = gaugeText(g);
      if (g && typeof g === "object" && typeof g.ok === "boolean") b.className = g.ok ? "ok" : "notok";
      tr.append(a, b);
      return tr;
    }));
  }

  function fillAdvice(advice) {
    const items = Array.isArray(advice) ? advice : advice ? [advice] : [];
    $("advice").replaceChildren(...items.map((t) => {
      const li = document.createElement("li");
      li.textContent = String(t);
      return li;
    }));
  }

  function drawDial(heading) {
    const canvas = $("dial"), ctx = canvas.getContext("2d");
    const w = canvas.width, r = w / 2 - 12;
    ctx.clearRect(0, 0, w, w);
    ctx.save();
    ctx.translate(w / 2, w / 2);
    ctx.strokeStyle = "#999";
    ctx.beginPath(); ctx.arc(0, 0, r, 0, 2 * Math.PI); ctx.stroke();
    ctx.fillStyle = "#555";
    ctx.font = "12px system-ui, sans-serif";
    ctx.textAlign = "center"; ctx.textBaseline = "middle";
    ["N", "E", "S", "W"].forEach((t, k) => {
      const a = (k * Math.PI) / 2;
      ctx.fillText(t, (r - 10) * Math.sin(a), -(r - 10) * Math.cos(a));
    });
    if (typeof heading === "number" && isFinite(heading)) {
      const a = (heading * Math.PI) / 180; // clockwise from north
      ctx.strokeStyle = "#c0262d"; ctx.lineWidth = 3;
      ctx.beginPath(); ctx.moveTo(0, 0); ctx.lineTo((r - 22) * Math.sin(a), -(r - 22) * Math.cos(a)); ctx.stroke();
    }
    ctx.restore();
  }

  function fillPanel(s) {
    $("n-samples").textContent = String(s.n_samples ?? 0);
    $("n-accepted").textContent = String(s.n_accepted ?? 0);
    $("n-skipped").textContent = String(s.n_skipped ?? 0);
    $("n-points").textContent = String(s.rawPts.length / 3);
    $("unit").textContent = String(s.unit ?? "?");
    const verdict = $("verdict");
    verdict.textContent = s.verdict ? String(s.verdict) : "waiting for a fit";
    verdict.className = "verdict " + String(s.verdict || "").split(/\s/)[0];
    $("predicted").textContent = typeof s.predicted_heading_error_deg === "number"
      ? num(s.predicted_heading_error_deg, 2) + "°" : "–";
    $("coverage").textContent = num(s.coverage ? s.coverage.percent : 0, 1);
    fillGauges(s.gauges);
    fillAdvice(s.advice);
    $("dial-box").hidden = !s.has_acc;
    if (s.has_acc) {
      $("heading").textContent = num(s.heading_deg, 1) + "°";
      drawDial(s.heading_deg);
    }
    const badge = $("connection");
    badge.textContent = s.frozen ? "frozen" : "live";
    badge.className = "badge " + (s.frozen ? "frozen" : "live");
    $("freeze").textContent = s.frozen ? "Resume" : "Freeze";
    const noCal = !s.calibration;
    for (const id of ["save-json", "export", "send"]) $(id).disabled = noCal;
  }

  function draw() {
    drawPending = false;
    drawView();
    if (!state) return;
    fillPanel(state);
    // the wall clock, as the server's sample times (Python's time.time()): the monotonic
    // performance.timeOrigin + now() drifted 17 ms from it within one test on a VM
    const now = Date.now();
    stats.frames += 1;
    stats.n_points = state.rawPts.length / 3;
    stats.coverage = state.coverage ? state.coverage.percent : 0;
    stats.seq = state.seq;
    // a frame counts once per newest sample: a refit, freeze or resume redraws old samples
    const t = state.last_sample_time;
    if (typeof t === "number" && !state.frozen && t !== lastSampleTime) {
      lastSampleTime = t;
      stats.latencies_ms.push(now - 1000 * state.last_sample_time);
      if (stats.latencies_ms.length > 5000) stats.latencies_ms.splice(0, 1000);
    }
  }

  // ------------------------------------------------------------------ commands
  function say(text, isError) {
    const m = $("message");
    m.textContent = text;
    m.className = isError ? "error" : "";
  }

  async function post(path, body) {
    const response = await fetch(path, {
      method: "POST",
      headers: { "Content-Type": "application/json", "X-Magfit-Token": token },
      body: JSON.stringify(body || {}),
    });
    if (!response.ok) {
      let why = response.statusText;
      try { why = (await response.json()).error || why; } catch (e) { /* not JSON */ }
      throw new Error(why);
    }
    return response;
  }

  function run(label, action) {
    return async () => {
      try { say(await action(), false); } catch (e) { say(label + ": " + e.message, true); }
    };
  }

  async function download(format) {
    const response = await post("/api/export", { format, force: $("force").checked });
    const blob = await response.blob();
    const match = /filename="([^"]+)"/.exec(response.headers.get("Content-Disposition") || "");
    const name = match ? match[1] : "calibration." + format;
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = name;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 60000);
    return "saved " + name + " (" + blob.size + " bytes)";
  }

  function option(value) {
    const o = document.createElement("option");
    o.value = o.textContent = value;
    return o;
  }

  function wire() {
    $("reset").addEventListener("click", run("reset", async () => {
      await post("/api/reset"); return "reset: the samples were cleared";
    }));
    $("freeze").addEventListener("click", run("freeze", async () => {
      const frozen = !(state && state.frozen);
      await post("/api/freeze", { frozen });
      return frozen ? "frozen: new samples are not used" : "resumed";
    }));
    $("save-json").addEventListener("click", run("save JSON", () => download("json")));
    $("export").addEventListener("click", run("export", () => download($("format").value)));
    $("writer").addEventListener("change", () => { $("template").hidden = $("writer").value !== "template"; });
    $("send").addEventListener("click", run("send", async () => {
      const writer = $("writer").value;
      const r = await post("/api/send", { writer, template: $("template").value, force: $("force").checked });
      const doc = await r.json();
      return "sent " + doc.bytes + " bytes (" + writer + ")";
    }));
    const canvas = $("view");
    let drag = null;
    canvas.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener("pointerup", () => { drag = null; });
    canvas.addEventListener("pointermove", (e) => {
      if (!drag) return;
      view.yaw += (e.clientX - drag[0]) * 0.01;
      view.pitch = Math.max(-1.55, Math.min(1.55, view.pitch + (e.clientY - drag[1]) * 0.01));
      drag = [e.clientX, e.clientY];
      if (!drawPending) { drawPending = true; requestAnimationFrame(draw); }
    });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      view.zoom = Math.max(0.3, Math.min(5, view.zoom * Math.exp(-e.deltaY * 0.001)));
      if (!drawPending) { drawPending = true; requestAnimationFrame(draw); }
    }, { passive: false });
    window.addEventListener("resize", () => requestAnimationFrame(draw));
  }

  async function start() {
    wire();
    const response = await fetch("/api/config");
    config = await response.json();
    $("format").replaceChildren(...config.formats.map(option));
    $("writer").replaceChildren(...config.writers.map(option));
    $("template").hidden = $("writer").value !== "template";
    const events = new EventSource("/events");
    events.onmessage = onSnapshot;
    events.onerror = () => {
      const badge = $("connection");
      badge.textContent = "disconnected";
      badge.className = "badge";
    };
    drawView();
  }

  start().catch((e) => say("could not start: " + e.message, true));
})();
