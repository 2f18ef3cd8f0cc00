// The dashboard page: polls the JSON API (dashboard/README.md) and redraws, never reloads.
// A failed poll marks the page "unreachable" and the next one tries again, so the page
// survives a learner restart; actors coming and going are just rows of the next answer.
"use strict";

const POLL_MS = 2000;
const EPISODE_MS = 4000;
const LAG_WARN = 5;
const $ = (id) => document.getElementById(id);

const charts = {
  eval: new LiveChart($("eval-chart"), 300),
  loss: new LiveChart($("loss-chart"), 210),
  speed: new LiveChart($("speed-chart"), 210),
  version: new LiveChart($("version-chart"), 170),
  sims: new LiveChart($("sims-chart"), 170),
  replay: new LiveChart($("replay-chart"), 150),
};
const board = new BoardView($("board"));
window.board = board; // for scripts driving the page (tests, screenshots)
window.charts = charts;
let lastOk = 0;
let failures = 0;

async function get(path) {
  const resp = await fetch(path, { cache: "no-store" });
  if (!resp.ok) throw new Error(`${path} answered ${resp.status}`);
  return resp.json();
}

function guarded(name, fn, ...args) {
  try { fn(...args); } catch (e) { console.error(`rendering ${name}:`, e); }
}

async function poll() {
  try {
    const [summary, evals, learner, actors, replay] = await Promise.all(
      ["summary", "eval?points=400", "learner?points=400", "actors?points=300", "replay?points=300"].map((p) => get("/api/" + p)));
    const unit = timeUnit(Math.max((summary.learner_state.train_time_s || 0) / 3600,
      ...evals.lines.flatMap((l) => l.points.map((p) => p.train_hours || 0))));
    guarded("header", renderHeader, summary);
    guarded("eval", renderEval, evals, unit);
    guarded("learner", renderLearner, learner, unit);
    guarded("actors", renderActors, actors);
    guarded("replay", renderReplay, replay);
    lastOk = Date.now();
    failures = 0;
  } catch (e) {
    failures += 1;
    console.warn("poll failed:", e);
  }
  renderConnection();
  setTimeout(poll, POLL_MS);
}

async function pollEpisode() {
  try {
    board.offer((await get("/api/episode")).episode);
  } catch (e) {
    console.warn("episode poll failed:", e);
  }
  setTimeout(pollEpisode, EPISODE_MS);
}

function renderConnection() {
  const conn = $("conn");
  if (failures === 0 && lastOk) {
    conn.className = "conn ok";
    conn.textContent = `live · updated ${Math.round((Date.now() - lastOk) / 1000)} s ago`;
  } else if (lastOk) {
    conn.className = "conn bad";
    conn.textContent = `learner unreachable, retrying (last answer ${Math.round((Date.now() - lastOk) / 1000)} s ago)`;
  } else {
    conn.className = "conn wait";
    conn.textContent = failures ? "learner unreachable, retrying…" : "connecting…";
  }
}

function duration(seconds) {
  if (seconds === null || seconds === undefined) return "–";
  const s = Math.round(seconds);
  const h = Math.floor(s / 3600);
  const m = Math.floor((s % 3600) / 60);
  if (h) return `${h} h ${String(m).padStart(2, "0")} min`;
  return m >= 10 ? `${m} min` : m ? `${m} min ${s % 60} s` : `${s} s`;
}

function renderHeader(s) {
  $("run").textContent = `run ${s.run}`;
  document.title = `TAT ${s.run}: ${s.agent.toUpperCase()} v${s.learner_state.version}`;
  const ev = s.eval.latest;
  const chips = [
    ["agent", s.agent.toUpperCase()],
    ["weights", s.learner_state.version >= 0 ? `v${s.learner_state.version}` : "none yet"],
    ["training", duration(s.learner_state.train_time_s)],
    ["latest eval", ev ? `${fmt(ev.mean_return, 1)} s (v${ev.version})` : "none yet"],
    ["actors", `${s.actors.live} live` + (s.actors.stale ? `, ${s.actors.stale} stale` : "")],
    ["self-play", `${fmt(s.actors.sims_per_s, 0)} sims/s`],
    ["positions", fmt(s.replay.positions, 0)],
    ["learner", `${fmt(s.learner_state.samples_per_s, 0)} samples/s` +
      (s.learner_state.busy_fraction == null ? "" : `, busy ${fmt(100 * s.learner_state.busy_fraction, 0)}%`)],
  ];
  if (s.bottleneck) {  // dashboard/bottleneck.py: which part bounds the run over the last minutes
    chips.push(["bound by", `${s.bottleneck.part} (learner busy ${fmt(100 * s.bottleneck.busy_fraction, 0)}%, ` +
      `ratio ${fmt(s.bottleneck.replay_ratio, 1)} of ${fmt(s.bottleneck.replay_ratio_target, 1)})`]);
  }
  if (s.learner_state.disk_mb != null) chips.push(["checkpoints", `${fmt(s.learner_state.disk_mb, 1)} MB on disk`]);
  $("headline").replaceChildren(...chips.map(([k, v]) => {
    const d = el("div", "", "chip");
    d.append(el("dt", k), el("dd", v));
    return d;
  }));
  $("health").replaceChildren(...s.health.map((h) => el("li", h.text, h.level)));
}

function renderEval(doc, unit) {
  charts.eval.set(Charts.evalChartData(doc, unit), Charts.evalChartOptions(doc, unit));
  const own = doc.lines.find((l) => l.own) || { points: [] };
  $("eval-chart").dataset.points = doc.lines.reduce((n, l) => n + l.points.length, 0);
  const best = Charts.bestPoints(doc).find((b) => b.own);
  $("eval-chart").dataset.best = best ? `v${best.version} ${best.mean_return}` : "";
  const games = new Map((own.selfplay || []).map((g) => [g.version, g]));
  $("eval-chart").dataset.selfplay = games.size;
  const rows = own.points.slice(-5).reverse().map((p) => {
    const tr = el("tr");
    const g = games.get(p.version);
    const band = p.half_width == null ? "" : ` ± ${fmt(p.half_width, 1)}`;
    tr.append(el("td", `v${p.version}`), el("td", duration(p.train_hours * 3600)), el("td", `${fmt(p.mean_return, 2)} s${band}`),
      el("td", p.episodes), el("td", `${fmt(p.wall_time_s, 1)} s`), el("td", g ? `${fmt(g.mean_return, 1)} s (${g.episodes})` : "–"));
    return tr;
  });
  if (!rows.length) rows.push(emptyRow(6, "no evaluation yet: the evaluator publishes one per weights version"));
  $("eval-table").tBodies[0].replaceChildren(...rows);
  renderAcrossRuns(doc.across_runs || []);
}

// dashboard/evals.py settings_across_runs: shown only when a setting has two runs or more.
function renderAcrossRuns(settings) {
  const table = $("across-table");
  table.hidden = !settings.length;
  table.tBodies[0].replaceChildren(...settings.map((a) => {
    const tr = el("tr");
    tr.append(el("td", a.setting), el("td", a.runs.length), el("td", `${fmt(a.mean, 1)} ± ${fmt(a.half_width, 1)} s`),
      el("td", `${fmt(a.lowest, 1)}-${fmt(a.highest, 1)} s`));
    return tr;
  }));
}

function emptyRow(span, text) {
  const tr = el("tr", "", "empty");
  const td = el("td", text);
  td.colSpan = span;
  tr.append(td);
  return tr;
}

function scaled(points, unit, positive) {
  return (points || []).map(([x, y]) => [x * unit.scale, positive && !(y > 0) ? null : y]);
}

function renderLearner(doc, unit) {
  const s = doc.series || {};
  const losses = ["losses/value", "losses/policy", "losses/q", "losses/total"].filter((k) => s[k] && s[k].length);
  const colors = { "losses/value": "#2f6fd0", "losses/policy": "#d9661f", "losses/q": "#7a55c7", "losses/total": "#333" };
  const x = { label: unit.name, value: (u, v) => fmt(v, 2) };
  charts.loss.set(align(losses.map((k) => scaled(s[k], unit, true))), {
    key: unit.name, series: [x, ...losses.map((k) => lineSeries(k.replace("losses/", ""), colors[k], k === "losses/total" ? { dash: [6, 4] } : {}))],
    scales: { x: { time: false }, y: { distr: 3 } }, axes: [Charts.trainingAxis(unit), Charts.logAxis("loss")],
  });
  charts.speed.set(align([scaled(s["learner/samples_per_s"], unit), scaled(s["learner/replay_ratio"], unit)]), {
    key: unit.name, series: [x, lineSeries("samples/s", "#1f9d55"), lineSeries("replay ratio", "#c23b6b", { scale: "r" })],
    scales: { x: { time: false } },
    axes: [Charts.trainingAxis(unit), axis("samples/s"), axis("replay ratio", { side: 1, scale: "r", grid: { show: false } })],
  });
  charts.version.set(align([scaled(s.versions, unit)]), {
    key: unit.name, series: [x, lineSeries("weights version", "#2f6fd0", { paths: uPlot.paths.stepped({ align: 1 }), points: { show: true, size: 4 } })],
    scales: { x: { time: false } }, axes: [Charts.trainingAxis(unit), axis("version")],
  });
}

function heartbeat(r) {
  const text = r.last_seen_s === null ? "–" : `${fmt(r.last_seen_s, 0)} s ago`;
  return r.stale ? `${text} · stale` : text;
}

function renderActors(doc) {
  const rows = doc.actors.map((r) => {
    const tr = el("tr", "", r.stale ? "stale" : "");
    tr.dataset.actor = r.id;
    const lag = el("td", r.weights_lag ?? "–", (r.weights_lag || 0) > LAG_WARN ? "warn" : "");
    tr.append(el("td", r.id, "id"), el("td", (r.agent || "?").toUpperCase()), el("td", r.games ?? "–"),
      el("td", fmt(r.sims_per_s, 0)), el("td", r.episodes ?? "–"), el("td", r.weights_version ?? "–"), lag,
      el("td", r.memory_mb == null ? "–" : `${fmt(r.memory_mb, 0)} MB`, "memory"),
      el("td", r.disk_mb == null ? "–" : `${fmt(r.disk_mb, 1)} MB`, "disk"),
      el("td", heartbeat(r), r.stale ? "bad" : ""));
    return tr;
  });
  if (!rows.length) rows.push(emptyRow(10, "no actor has sent a heartbeat yet"));
  $("actors").tBodies[0].replaceChildren(...rows);
  const t = doc.total;
  const foot = el("tr");
  foot.append(el("td", `${t.live} live`), el("td", t.stale ? `${t.stale} stale` : ""), el("td", t.games),
    el("td", fmt(t.sims_per_s, 0)), el("td", t.episodes), el("td", doc.newest_version >= 0 ? `newest v${doc.newest_version}` : ""),
    el("td", ""), el("td", ""), el("td", ""), el("td", t.gone ? `${t.gone} gone` : ""));
  $("actors").tFoot.replaceChildren(foot);
  $("actors-note").textContent = `stale after ${doc.stale_after_s} s without a heartbeat; lag = versions behind the newest`;
  const sims = doc.series ? doc.series["selfplay/sims_per_s"] : [];
  charts.sims.set(align([sims || []]), {
    series: [{}, lineSeries("simulations/s", "#1f9d55", { fill: "rgba(31,157,85,0.08)" })],
    scales: { x: Charts.TIME_X }, axes: [Charts.timeAxis(), axis("sims/s")],
  });
}

function renderReplay(doc) {
  const l = doc.latest;
  const facts = [["positions stored", fmt(l.positions, 0)], ["episodes", fmt(l.episodes, 0)],
    ["ingest", `${fmt(l.stored_positions_per_s, 1)} positions/s`], ["", `${fmt(l.stored_per_s, 2)} episodes/s`],
    ["training window", `${fmt(l.window_positions, 0)} positions`], ["duplicates", fmt(l.duplicates, 0)],
    ["store on disk", l.disk_mb == null ? "–" : `${fmt(l.disk_mb, 1)} MB`]];
  $("replay-facts").replaceChildren(...facts.flatMap(([k, v]) => [el("dt", k), el("dd", v)]));
  const reasons = Object.entries(doc.rejected);
  const rows = reasons.map(([reason, n]) => {
    const tr = el("tr", "", "warn");
    tr.append(el("td", reason), el("td", n));
    return tr;
  });
  if (!rows.length) rows.push(emptyRow(2, "none rejected"));
  $("rejected").tBodies[0].replaceChildren(...rows);
  const s = doc.series || {};
  charts.replay.set(align([s["replay/positions"] || [], s["replay/stored_positions_per_s"] || []]), {
    series: [{}, lineSeries("positions stored", "#2f6fd0"), lineSeries("ingest positions/s", "#d9661f", { scale: "r" })],
    scales: { x: Charts.TIME_X },
    axes: [Charts.timeAxis(), axis("positions"), axis("per s", { side: 1, scale: "r", grid: { show: false } })],
  });
}

setInterval(renderConnection, 1000);
poll();
pollEpisode();
