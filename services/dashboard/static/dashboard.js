/* TeLL-Drive dashboard: polls /api/overview and /api/training, updates Chart.js charts in place. */
"use strict";

const PALETTE = ["#2563eb", "#dc2626", "#16a34a", "#d97706", "#7c3aed", "#0891b2",
                 "#db2777", "#65a30d", "#ea580c", "#4b5563", "#0d9488", "#9333ea"];
const color = (i) => PALETTE[i % PALETTE.length];
let pollMs = 2000;

Chart.defaults.animation = false;
Chart.defaults.maintainAspectRatio = false;
Chart.defaults.font.size = 11;
Chart.defaults.plugins.legend.labels.boxWidth = 12;

const clock = (t) => new Date(t * 1000).toLocaleTimeString([], { hour12: false });

function lineChart(id, xTitle, timeAxis, yOptions) {
  const x = { type: "linear", title: { display: true, text: xTitle } };
  if (timeAxis) x.ticks = { callback: (v) => clock(v), maxTicksLimit: 6, precision: 0 };
  return new Chart(document.getElementById(id), {
    type: "line",
    data: { datasets: [] },
    options: {
      parsing: false,
      spanGaps: false,
      elements: { point: { radius: 0 }, line: { borderWidth: 1.5 } },
      scales: { x, y: Object.assign({ beginAtZero: true }, yOptions || {}) },
      plugins: { legend: { position: "bottom" } },
    },
  });
}

const charts = {
  ret: lineChart("chart-return", "step", false, { beginAtZero: false }),
  success: lineChart("chart-success", "step", false, { min: 0, max: 1 }),
  kl: lineChart("chart-kl", "step", false),
  coverage: lineChart("chart-coverage", "step", false, { min: 0, max: 1 }),
  decideRate: lineChart("chart-decide-rate", "time", true),
  decideLatency: lineChart("chart-decide-latency", "time", true),
  teacherLatency: lineChart("chart-teacher-latency", "time", true),
  memory: lineChart("chart-memory", "time", true),
  fallbacks: new Chart(document.getElementById("chart-fallbacks"), {
    type: "bar",
    data: { labels: [], datasets: [{ label: "fallbacks", data: [], backgroundColor: "#d97706" }] },
    options: { indexAxis: "y", plugins: { legend: { display: false } },
               scales: { x: { beginAtZero: true, ticks: { precision: 0 } } } },
  }),
};

/* Replace a chart's datasets, keeping dataset objects (and their colours) stable by label. */
function setDatasets(chart, wanted) {
  const old = new Map(chart.data.datasets.map((d) => [d.label, d]));
  chart.data.datasets = wanted.map((w, i) => {
    // One dataset object per entry: Chart.js breaks ("reading 'controller'") when one object
    // is in a chart twice, as two runs with one label once made it.
    const d = old.get(w.label) || { label: w.label };
    old.delete(w.label);
    d.data = w.data;
    d.borderColor = d.backgroundColor = w.color || color(i);
    d.borderDash = w.dash || [];
    return d;
  });
  chart.update("none");
}

const toXY = (pairs) => pairs.map(([x, y]) => ({ x, y }));

function historySeries(history, key, label, colorIndex, dash) {
  return { label, color: color(colorIndex), dash,
           data: history.map((p) => ({ x: p.t, y: p[key] === undefined ? null : p[key] })) };
}

function text(tag, content, cls) {
  const el = document.createElement(tag);
  el.textContent = content;
  if (cls) el.className = cls;
  return el;
}

/* A service's status, from its probes: up (/readyz 2xx), degraded (ready, parts listed),
   not ready (/healthz answers, /readyz 503), down (no answer). */
const STATUS_LABELS = { up: "up", degraded: "degraded", not_ready: "not ready", down: "down" };

function healthNote(s) {
  const parts = [];
  if (s.degraded && s.degraded.length) parts.push("degraded: " + s.degraded.join(", "));
  if (s.state && s.status !== "up") parts.push(s.state);
  if (s.error) parts.push(s.error);
  return parts.join("; ");
}

function renderHealth(services) {
  const body = document.querySelector("#health tbody");
  body.replaceChildren(...services.map((s) => {
    const row = document.createElement("tr");
    row.dataset.service = s.name;
    row.dataset.status = s.status;
    const status = document.createElement("td");
    status.append(text("span", STATUS_LABELS[s.status] || s.status, "status " + s.status));
    if (s.state) status.title = s.state;
    row.append(text("td", s.name), status, text("td", s.http_status ?? "–"),
               text("td", s.latency_ms == null ? "–" : s.latency_ms.toFixed(1) + " ms"),
               text("td", s.url), text("td", healthNote(s)));
    return row;
  }));
}

function renderStats(o) {
  const items = [];
  const ms = (v) => (v == null ? "–" : v.toFixed(3) + " ms");
  if (o.memory) items.push(["memory records", o.memory.records_total],
                           ["memory search p95", ms(o.memory.search_latency.p95_ms)]);
  if (o.teacher) {
    const advice = Object.values(o.teacher.advice).reduce((a, b) => a + b, 0);
    const fallbacks = Object.values(o.teacher.fallbacks).reduce((a, b) => a + b, 0);
    const scope = o.teacher.scope === "all processes" ? " (all processes)" : "";
    items.push(["teacher advice" + scope, advice], ["teacher fallbacks", fallbacks],
               ["teacher p95", ms(o.teacher.latency.p95_ms)]);
  }
  if (o.student) {
    const n = Object.values(o.student.decisions).reduce((a, b) => a + b, 0);
    const errors = Object.values(o.student.errors).reduce((a, b) => a + b, 0);
    const versions = Object.entries(o.student.versions).map(([k, v]) => `${k} v${v}`).join(", ");
    items.push(["decisions", n], ["refused", errors], ["/decide p95", ms(o.student.latency.p95_ms)],
               ["models", versions || "–"]);
  }
  document.getElementById("stats").replaceChildren(...items.map(([k, v]) => {
    const el = text("span", k + ": ");
    el.append(text("b", String(v)));
    return el;
  }));
}

function renderOverview(o) {
  pollMs = o.poll_ms || pollMs;
  renderHealth(o.services);
  renderStats(o);
  const h = o.history;
  setDatasets(charts.decideRate, [historySeries(h, "student_rps", "decisions/s", 0),
                                  historySeries(h, "student_errors_rps", "refused/s", 1)]);
  setDatasets(charts.decideLatency, [historySeries(h, "student_p50_ms", "p50", 0),
                                     historySeries(h, "student_p95_ms", "p95", 1)]);
  setDatasets(charts.teacherLatency, [historySeries(h, "teacher_p50_ms", "p50", 0),
                                      historySeries(h, "teacher_p95_ms", "p95", 1),
                                      historySeries(h, "teacher_rps", "advice/s", 2, [4, 3])]);
  const scenarios = [...new Set(h.flatMap((p) => Object.keys(p.memory_records || {})))].sort();
  setDatasets(charts.memory, scenarios.map((s, i) => ({
    label: s, color: color(i),
    data: h.map((p) => ({ x: p.t, y: p.memory_records ? (p.memory_records[s] ?? 0) : null })),
  })));
  const fallbacks = o.teacher ? Object.entries(o.teacher.fallbacks).sort() : [];
  charts.fallbacks.data.labels = fallbacks.map(([cause]) => cause);
  charts.fallbacks.data.datasets[0].data = fallbacks.map(([, n]) => n);
  charts.fallbacks.update("none");
  const when = o.scraped_at ? clock(o.scraped_at) : "not yet";
  document.getElementById("updated").textContent = "scraped " + when;
}

function renderTraining(t) {
  const per = (kind, key, suffix, dash) => t.runs
    .map((r, i) => ({ run: r, i }))
    .filter(({ run }) => (run[kind][key] || []).length > 0)
    .map(({ run, i }) => ({ label: run.id + suffix, color: color(i), dash,
                            data: toXY(run[kind][key]) }));
  setDatasets(charts.ret, [...per("train", "ep_return", ""),
                           ...per("eval", "mean_return", " (eval)", [5, 3])]);
  setDatasets(charts.success, [...per("train", "ep_success", ""),
                               ...per("eval", "success_rate", " (eval)", [5, 3])]);
  setDatasets(charts.kl, per("train", "kl_to_teacher", ""));
  setDatasets(charts.coverage, per("train", "teacher_coverage", ""));
  renderVideos(t.runs.filter((r) => r.video));
  const sources = Object.entries(t.sources).map(([k, v]) => `${k}: ${v}`).join("; ");
  document.getElementById("training-note").textContent =
    `training runs: ${t.runs.length}` + (sources ? ` (${sources})` : " (no source configured)");
}

/* One figure per run with a recorded episode; an element is replaced only when its video
   changes, so that playback is not restarted by every poll. */
function renderVideos(runs) {
  const box = document.getElementById("videos");
  if (!runs.length) return;
  const keep = new Map([...box.querySelectorAll("figure")].map((f) => [f.dataset.run, f]));
  box.replaceChildren(...runs.map((r) => {
    const v = r.video;
    let fig = keep.get(r.id);
    if (!fig || fig.dataset.url !== v.url) {
      fig = document.createElement("figure");
      fig.dataset.run = r.id;
      fig.dataset.url = v.url;
      let media;
      if (v.media_type === "image/gif") {
        media = document.createElement("img");
        media.alt = `episode of run ${r.id}`;
      } else {
        media = document.createElement("video");
        Object.assign(media, { muted: true, loop: true, autoplay: true, controls: true,
                               playsInline: true, preload: "auto" });
      }
      media.src = v.url;
      fig.append(media, text("figcaption", `${r.id} · ${v.scenario || "?"}` +
                                           (v.step == null ? "" : ` · step ${v.step}`)));
    }
    return fig;
  }));
}

async function getJSON(path) {
  const r = await fetch(path, { cache: "no-store" });
  if (!r.ok) throw new Error(`${path}: HTTP ${r.status}`);
  return r.json();
}

async function poll() {
  try {
    const [overview, training] = await Promise.all([getJSON("/api/overview"),
                                                    getJSON("/api/training")]);
    renderOverview(overview);
    renderTraining(training);
  } catch (err) {
    document.getElementById("updated").textContent = "dashboard unreachable: " + err.message;
  }
  setTimeout(poll, pollMs);
}

poll();
