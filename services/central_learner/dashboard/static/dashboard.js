// Renders the central learner's /api/state; live through /api/events (server-sent events), else polling.
"use strict";

const $ = (sel) => document.querySelector(sel);

function esc(value) {
  return String(value ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}

function ago(iso) {
  if (!iso) return "never";
  const s = (Date.now() - Date.parse(iso)) / 1000;
  return s < 90 ? `${Math.max(0, s).toFixed(1)} s ago` : `${(s / 60).toFixed(1)} min ago`;
}

function time(iso) {
  return iso ? new Date(iso).toLocaleTimeString() : "";
}

function pct(x) {
  return x === undefined || x === null ? "–" : `${(100 * x).toFixed(0)}%`;
}

function renderHeader(state) {
  $("#node-id").textContent = state.node_id;
  const cur = state.current;
  $("#current-version").textContent = cur ? `v${cur.version}` : "none";
  $("#current-detail").textContent = cur ? `sequence ${cur.sequence}, ${cur.reason} at ${time(cur.at)}` : "";
}

function renderNodes(state) {
  const current = state.current ? state.current.version : null;
  const rows = state.nodes.nodes.map((n) => {
    const cls = !n.alive ? "gone" : n.stale ? "stale" : "live";
    const behind = current !== null && n.vlwa_version !== current && n.role !== "central_learner";
    const residual = Object.entries(n.residual_versions).map(([k, v]) => `${esc(k)}: v${v}`).join(", ");
    const stats = ["success_rate", "intervention_rate", "episodes", "requests"]
      .filter((k) => k in n.stats)
      .map((k) => `${k} ${k.endsWith("rate") ? pct(n.stats[k]) : n.stats[k]}`)
      .join(" · ");
    return `<tr data-node="${esc(n.role)}/${esc(n.node_id)}">
      <td>${esc(n.role)}</td><td>${esc(n.node_id)}</td><td><span class="badge ${cls}">${cls}</span></td>
      <td class="served ${behind ? "behind" : ""}">${n.vlwa_version === null ? "–" : "v" + n.vlwa_version}</td>
      <td>${residual}</td><td>${ago(n.last_heartbeat)}</td><td class="stats">${esc(stats)}</td></tr>`;
  });
  $("#nodes tbody").innerHTML = rows.join("") || `<tr><td colspan="7" class="muted">no nodes seen yet</td></tr>`;
}

function renderTimeline(state) {
  const entries = state.nodes.timeline.slice(0, 8);
  const worst = Math.max(0.5, ...entries.flatMap((e) => Object.values(e.swaps).map((s) => s.latency_s)));
  $("#timeline").innerHTML = entries.map((e) => {
    const swaps = Object.entries(e.swaps).sort((a, b) => a[1].latency_s - b[1].latency_s);
    const bars = swaps.map(([name, s]) => `<div class="bar" data-node="${esc(name)}">
        <span class="name">${esc(name)}</span>
        <span class="track"><span class="fill ${s.joined ? "joined" : ""}" style="width:${(100 * s.latency_s) / worst}%"></span></span>
        <span class="value">${s.joined ? "joined " : ""}${s.latency_s.toFixed(2)} s</span></div>`);
    const pending = e.pending.length ? `<div class="muted">waiting for: ${e.pending.map(esc).join(", ")}</div>` : "";
    return `<div class="entry" data-version="${e.version}" data-sequence="${e.sequence}">
      <strong>v${e.version}</strong> <span class="muted">#${e.sequence} ${esc(e.reason)} at ${time(e.announced_at)}</span>
      ${bars.join("")}${pending}</div>`;
  }).join("") || `<div class="muted">no announcement seen yet</div>`;
}

function sparkline(samples) {
  if (samples.length < 2) return "";
  const t0 = Date.parse(samples[0].t), t1 = Date.parse(samples[samples.length - 1].t);
  const x = (s) => (1000 * (Date.parse(s.t) - t0)) / Math.max(1, t1 - t0);
  const line = (key) => samples.map((s) => `${x(s).toFixed(1)},${(100 - 100 * s[key]).toFixed(1)}`).join(" ");
  const marks = samples.filter((s, i) => i > 0 && s.vlwa_version !== samples[i - 1].vlwa_version)
    .map((s) => `<line x1="${x(s)}" x2="${x(s)}" y1="0" y2="100" stroke="#999" stroke-dasharray="4"/>`
      + `<text x="${x(s) + 5}" y="12" font-size="12" fill="#666">v${s.vlwa_version}</text>`);
  return `<svg class="spark" viewBox="0 0 1000 100" preserveAspectRatio="none">
    <polyline points="${line("success_rate")}" fill="none" stroke="#1b8a4b" stroke-width="2"/>
    <polyline points="${line("autonomous_rate")}" fill="none" stroke="#2b6cb0" stroke-width="3"/>
    <polyline points="${line("intervention_rate")}" fill="none" stroke="#b7791f" stroke-width="2"/>${marks.join("")}</svg>`;
}

function renderRates(state) {
  const edges = Object.entries(state.nodes.rates);
  $("#rates").innerHTML = edges.map(([edge, samples]) => {
    const byVersion = {};
    for (const s of samples) byVersion[s.vlwa_version ?? "–"] = s;
    const rows = Object.entries(byVersion).map(([v, s]) =>
      `<tr><td>${v === "–" ? v : "v" + v}</td><td class="autonomous">${pct(s.autonomous_rate)}</td><td>${pct(s.success_rate)}</td><td>${pct(s.intervention_rate)}</td><td>${s.episodes}</td></tr>`);
    return `<div data-edge="${esc(edge)}"><strong>${esc(edge)}</strong>
      <table><thead><tr><th>VLWA</th><th>autonomous success</th><th>success (with the operator)</th><th>interventions</th><th>episodes (window)</th></tr></thead>
      <tbody>${rows.join("")}</tbody></table>${sparkline(samples)}</div>`;
  }).join("") || `<div class="muted">no edge heartbeat with rates yet</div>`;
}

function renderLoop(state) {
  const l = state.outer_loop, d = state.dataset;
  const every = l.every_minutes ? ` or every ${l.every_minutes} min` : "";
  const rounds = l.history.slice(-6).reverse().map((r) =>
    `<tr><td>${r.round}</td><td><span class="badge ${r.outcome}">${r.outcome}</span></td>
     <td>${r.candidate_version ? "v" + r.candidate_version : "–"}</td><td>${pct(r.candidate_scores.success_rate)} vs ${pct(r.base_scores.success_rate)}</td>
     <td class="muted">${esc(r.reason)}</td></tr>`);
  $("#outer-loop").innerHTML = `<div>phase <strong id="loop-phase">${esc(l.phase)}</strong> ·
    new successes ${l.new_successes}/${l.every_successes}${every} · margin ${l.margin}</div>
    <div class="muted">dataset: ${d.post_training} post-training, ${d.episodes} forwarded (${d.successes} successful, ${d.with_interventions} with interventions)</div>
    <table><thead><tr><th>round</th><th>outcome</th><th>candidate</th><th>success vs base</th><th>note</th></tr></thead>
    <tbody>${rounds.join("")}</tbody></table>`;
}

function renderVersions(state) {
  $("#versions tbody").innerHTML = state.versions.map((v) => `<tr data-version="${v.version}">
    <td>v${v.version}</td><td><span class="badge ${v.status}">${v.status}</span></td><td>${v.parent ? "v" + v.parent : "–"}</td>
    <td>${time(v.created_at)}</td><td>${pct(v.scores.success_rate)}</td><td>${v.scores.task_score?.toFixed(1) ?? "–"}</td>
    <td class="muted">${v.data.episodes} episodes, ${v.data.successes} successes, ${v.data.interventions} interventions</td>
    <td class="muted">${esc(v.rejection || v.data.notes)}</td></tr>`).join("");
}

function render(state) {
  renderHeader(state);
  renderNodes(state);
  renderTimeline(state);
  renderRates(state);
  renderLoop(state);
  renderVersions(state);
}

function setConnection(text, cls) {
  const el = $("#connection");
  el.textContent = text;
  el.className = `badge ${cls}`;
}

let pollTimer = null;

async function poll() {
  try {
    const r = await fetch("/api/state", { cache: "no-store" });
    if (r.ok) {
      render(await r.json());
      setConnection("polling", "stale");
    }
  } catch (e) {
    setConnection("unreachable", "gone");
  }
}

function connect() {
  if (!window.EventSource) {
    pollTimer = setInterval(poll, 2000);
    poll();
    return;
  }
  const source = new EventSource("/api/events");
  source.addEventListener("state", (ev) => {
    if (pollTimer) { clearInterval(pollTimer); pollTimer = null; }
    setConnection("live", "live");
    render(JSON.parse(ev.data));
  });
  source.onerror = () => {
    // EventSource reconnects by itself; poll meanwhile so the page keeps moving.
    if (!pollTimer) pollTimer = setInterval(poll, 2000);
  };
}

connect();
