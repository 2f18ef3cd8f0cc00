// Charts of the dashboard, drawn with the vendored uPlot (static/vendor/README.md).
// A LiveChart owns one uPlot in one element: set(data, series, opts) redraws in place while
// the set of series stays the same, and rebuilds the plot when it changes (a new run's line).
"use strict";

const COLORS = { dqn: "#d9661f", expi: "#2f6fd0", expire: "#1f9d55", unknown: "#7a55c7" };
const PALETTE = ["#2f6fd0", "#d9661f", "#1f9d55", "#c23b6b", "#7a55c7", "#8a6d1d"];
const GREY = "#8a8f98";

class LiveChart {
  constructor(el, height) {
    this.el = el;
    this.height = height || el.clientHeight || 220;
    this.plot = null;
    this.signature = "";
    new ResizeObserver(() => this.resize()).observe(el);
  }

  width() { return Math.max(200, Math.floor(this.el.clientWidth)); }

  set(data, opts) {
    const signature = JSON.stringify(opts.series.map((s) => [s.label, s.scale])) + (opts.key || "");
    if (this.plot && signature === this.signature) {
      this.plot.setData(data);
      return;
    }
    if (this.plot) this.plot.destroy();
    this.signature = signature;
    const legend = { live: true, ...(opts.legend || {}) }; // hovering shows each series' value there
    this.plot = new uPlot({ ...opts, legend, width: this.width(), height: this.height }, data, this.el);
  }

  resize() {
    if (this.plot) this.plot.setSize({ width: this.width(), height: this.height });
  }
}

// x values in hours, shown in minutes while the run is younger than two hours; ticks at
// whole steps a reader counts in (never 2.5 minutes).
function timeUnit(maxHours) {
  return maxHours < 2
    ? { name: "training minutes", scale: 60, incrs: [0.25, 0.5, 1, 2, 5, 10, 15, 20, 30, 60] }
    : { name: "training hours", scale: 1, incrs: [0.25, 0.5, 1, 2, 3, 4, 6, 12, 24, 48, 96, 168, 336] };
}

// The x axis of the charts against the learner's training time (the thesis's x axis).
function trainingAxis(unit) {
  return axis(unit.name, { incrs: unit.incrs });
}

// Tick labels: thousands as "12k" so that wide numbers fit the axis.
function tickValues(u, splits, axisIdx, space, incr) {
  const decimals = Math.max(0, -Math.floor(Math.log10(incr || 1)));
  return splits.map((v) => {
    if (v === null) return null;
    if (Math.abs(v) >= 1e6) return `${+(v / 1e6).toFixed(Math.max(0, decimals - 6))}M`;
    if (Math.abs(v) >= 1e4) return `${+(v / 1e3).toFixed(Math.max(0, decimals - 3))}k`;
    return v.toFixed(Math.min(decimals, 6));
  });
}

function axis(label, extra) {
  return { label, stroke: "#444", grid: { stroke: "#eceef1" }, ticks: { stroke: "#d7dae0" }, values: tickValues, ...extra };
}

// The x axis of a series against the clock (not training time): uPlot's time labels.
function timeAxis() {
  return { label: "wall-clock time", stroke: "#444", grid: { stroke: "#eceef1" }, ticks: { stroke: "#d7dae0" } };
}

function fmt(v, digits) {
  if (v === null || v === undefined || !isFinite(v)) return "–";
  const a = Math.abs(v);
  if (a >= 1e6) return (v / 1e6).toFixed(2) + " M";
  if (a >= 1e4) return (v / 1e3).toFixed(1) + " k";
  if (a >= 100) return v.toFixed(0);
  return v.toFixed(digits === undefined ? 2 : digits);
}

// Several [x, y] point lists on one x axis: uPlot's aligned form [xs, ys1, ys2, ...].
function align(lists) {
  const xs = [...new Set(lists.flatMap((l) => l.map((p) => p[0])))].filter((x) => x !== null).sort((a, b) => a - b);
  const index = new Map(xs.map((x, i) => [x, i]));
  const out = [xs];
  for (const list of lists) {
    const ys = new Array(xs.length).fill(null);
    for (const [x, y] of list) if (x !== null) ys[index.get(x)] = y;
    out.push(ys);
  }
  return out;
}

// Labels at the right end of horizontal reference lines (drawn after the series).
function labelHook(labels) {
  return (u) => {
    const ctx = u.ctx;
    ctx.save();
    ctx.font = `${Math.round(11 * devicePixelRatio)}px system-ui, sans-serif`;
    ctx.textBaseline = "bottom";
    const left = u.bbox.left + 6 * devicePixelRatio;
    const right = u.bbox.left + u.bbox.width - 4 * devicePixelRatio;
    for (const { y, text, color, left: atLeft, below } of labels) {
      const py = u.valToPos(y, "y", true);
      if (py < u.bbox.top || py > u.bbox.top + u.bbox.height) continue;
      ctx.fillStyle = color;
      ctx.textAlign = atLeft ? "left" : "right";
      ctx.textBaseline = below ? "top" : "bottom";
      ctx.fillText(text, atLeft ? left : right, py + (below ? 2 : -2) * devicePixelRatio);
    }
    ctx.restore();
  };
}

// The best evaluated version of each line: the first of the highest (as the evaluator keeps it).
function bestPoints(doc) {
  return doc.lines.filter((l) => l.points.length).map((l) => {
    const best = l.points.reduce((b, p) => (p.mean_return > b.mean_return ? p : b));
    return { ...best, color: COLORS[l.agent] || GREY, own: l.own };
  });
}

// A ring on each line's best version, labelled "best v12 41.7 s".
function bestHook(best, unit) {
  return (u) => {
    const ctx = u.ctx;
    ctx.save();
    ctx.font = `${Math.round(11 * devicePixelRatio)}px system-ui, sans-serif`;
    ctx.textAlign = "center";
    ctx.textBaseline = "bottom";
    for (const b of best) {
      const px = u.valToPos(b.train_hours * unit.scale, "x", true), py = u.valToPos(b.mean_return, "y", true);
      ctx.strokeStyle = ctx.fillStyle = b.color;
      ctx.lineWidth = 2 * devicePixelRatio;
      ctx.beginPath();
      ctx.arc(px, py, 7 * devicePixelRatio, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.fillText(`best v${b.version} ${fmt(b.mean_return, 1)} s`, px, py - 9 * devicePixelRatio);
    }
    ctx.restore();
  };
}

// The lines of the evaluation chart: each run's network-only evaluations, and beside the own
// run's the self-play return of each version (network plus search, the replay's episodes).
function evalLines(doc) {
  const runs = doc.lines.filter((l) => l.points.length || l.own);
  const out = runs.map((l, i) => ({ kind: "eval", line: l, points: l.points,
    color: COLORS[l.agent] || PALETTE[i % PALETTE.length] }));
  for (const o of [...out]) {
    if ((o.line.selfplay || []).length) out.push({ kind: "selfplay", line: o.line, points: o.line.selfplay, color: o.color });
  }
  return out;
}

// The 95% band of each line's points (half_width over the episodes), under the lines.
function bandHook(lines, unit) {
  return (u) => {
    const ctx = u.ctx;
    ctx.save();
    ctx.beginPath();
    ctx.rect(u.bbox.left, u.bbox.top, u.bbox.width, u.bbox.height);
    ctx.clip();
    for (const l of lines) {
      const pts = l.points.filter((p) => p.half_width != null && p.mean_return != null && p.train_hours != null);
      if (pts.length < 1) continue;
      const x = (p) => u.valToPos(p.train_hours * unit.scale, "x", true);
      ctx.beginPath();
      pts.forEach((p, i) => (i ? ctx.lineTo : ctx.moveTo).call(ctx, x(p), u.valToPos(p.mean_return + p.half_width, "y", true)));
      [...pts].reverse().forEach((p) => ctx.lineTo(x(p), u.valToPos(p.mean_return - p.half_width, "y", true)));
      ctx.closePath();
      ctx.globalAlpha = l.kind === "selfplay" ? 0.10 : 0.16;
      ctx.fillStyle = l.color;
      ctx.fill();
    }
    ctx.restore();
  };
}

function evalChartOptions(doc, unit) {
  const lines = evalLines(doc);
  const series = [{ label: unit.name, value: (u, v) => fmt(v, 2) }];
  for (const l of lines) {
    const name = `${l.line.agent.toUpperCase()} (${l.line.run})`;
    series.push(l.kind === "eval"
      ? { label: `${name}: network alone`, stroke: l.color, width: 2.5, spanGaps: true, points: { show: true, size: 6 },
          value: (u, v) => fmt(v, 1) + " s" }
      : { label: `${name}: self-play with search`, stroke: l.color, width: 1.5, dash: [6, 3], spanGaps: true,
          points: { show: true, size: 4 }, value: (u, v) => fmt(v, 1) + " s" });
  }
  const labels = [];
  for (const r of doc.references) {
    const color = COLORS[r.agent] || GREY;
    series.push({ label: `thesis ${r.agent.toUpperCase()} ${r.mean_return} s (~${r.train_hours} h)`, stroke: color,
      width: 1.5, dash: [8, 5], points: { show: false }, value: () => r.mean_return + " s" });
    labels.push({ y: r.mean_return, text: `thesis ${r.agent.toUpperCase()} ${r.mean_return} s`, color });
  }
  doc.baselines.forEach((b, i) => {
    series.push({ label: `${b.policy} ${b.mean_return} s`, stroke: GREY, width: 1.25, dash: [2, 4],
      points: { show: false }, value: () => b.mean_return + " s" });
    // baselines sit 0.7 s apart: the lowest labelled under its line, the others above
    const name = b.policy.replace("uniformly ", "");
    labels.push({ y: b.mean_return, text: `${name} ${b.mean_return.toFixed(1)} s`, color: "#5d626b", left: true, below: i === 0 });
  });
  return {
    key: unit.name, series,
    scales: { x: { time: false }, y: { range: (u, lo, hi) => [Math.min(20, Math.floor(lo - 1)), Math.max(40, Math.ceil(hi + 1))] } },
    axes: [trainingAxis(unit), axis("mean return (s)")],
    hooks: { drawAxes: [bandHook(lines, unit)], draw: [labelHook(labels), bestHook(bestPoints(doc), unit)] },
  };
}

function evalChartData(doc, unit) {
  const lists = evalLines(doc).map((l) => l.points.map((p) => [p.train_hours * unit.scale, p.mean_return]));
  const allX = lists.flat().map((p) => p[0]);
  const span = [0, Math.max(...allX, 0) || 1];
  const data = align([...lists, span.map((x) => [x, null])]);
  data.pop(); // the span list only widens x to [0, max]
  for (const r of doc.references) data.push(data[0].map(() => r.mean_return));
  for (const b of doc.baselines) data.push(data[0].map(() => b.mean_return));
  return data;
}

// A time x scale that stays readable with a single point (uPlot would span years).
const TIME_X = { time: true, range: (u, lo, hi) => (hi - lo < 60 ? [hi - 60, hi + 5] : [lo, hi]) };

// A log-scale y axis with grid lines and labels on powers of ten only.
function logAxis(label) {
  const decade = (u, splits) => splits.map((v) => (Math.abs(Math.log10(v) % 1) < 1e-9 ? v : null));
  const values = (u, splits) => splits.map((v) => (v === null ? null : v >= 1e4 ? `${v / 1e3}k` : String(+v.toPrecision(3))));
  return axis(label, { values, filter: decade, grid: { stroke: "#eceef1", filter: decade },
    ticks: { stroke: "#d7dae0", filter: decade } });
}

function lineSeries(label, color, extra) {
  return { label, stroke: color, width: 2, spanGaps: true, points: { show: false }, value: (u, v) => fmt(v, 3), ...extra };
}

window.Charts = { evalLines, TIME_X, logAxis, timeAxis, trainingAxis, bestPoints, LiveChart, timeUnit, axis, fmt, align, evalChartOptions, evalChartData, lineSeries, COLORS, PALETTE, GREY };
