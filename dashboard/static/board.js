// The board view: the newest finished episode, state by state (GET /api/episode?id=&step=).
// The map is drawn as tat.sim.board draws it: row y = 0 (the spawner's) on top, column x.
"use strict";

const ACTION_LABELS = ["idle", "target x−1", "target x+1", "target y−1", "target y+1",
  "build house", "build turret", "build tesla", "build wall", "remove"];
const LETTERS = { main: "M", house: "H", turret: "T", tesla: "E", wall: "W" };
const SIZE = 13;
const SPAWNER = [6, 0];

class BoardView {
  constructor(root) {
    this.root = root;
    this.episode = null;     // the header of the episode shown
    this.pending = null;     // a newer episode waiting for the play-through to end
    this.t = 0;
    this.cache = new Map();  // step -> state, for the episode shown
    this.timer = null;
    this.initial = Number(new URLSearchParams(location.search).get("t") || 0);
    this.cells = this.buildGrid();
    this.$ = (id) => document.getElementById(id);
    this.$("first").onclick = () => this.go(0);
    this.$("prev").onclick = () => this.go(this.t - 1);
    this.$("next").onclick = () => this.go(this.t + 1);
    this.$("play").onclick = () => (this.timer ? this.stop() : this.play());
    this.$("scrub").oninput = (e) => this.go(Number(e.target.value));
    this.$("follow").onchange = () => this.pending && !this.timer && this.offer(this.pending);
  }

  buildGrid() {
    const cells = [];
    const corner = document.createElement("div");
    corner.className = "axis";
    this.root.append(corner);
    for (let x = 0; x < SIZE; x++) this.root.append(this.axisLabel(x));
    for (let y = 0; y < SIZE; y++) {
      this.root.append(this.axisLabel(y));
      for (let x = 0; x < SIZE; x++) {
        const cell = document.createElement("div");
        cell.dataset.x = x;
        cell.dataset.y = y;
        cell.title = `[${x}, ${y}]`;
        this.root.append(cell);
        cells.push(cell);
      }
    }
    return cells;
  }

  axisLabel(n) {
    const el = document.createElement("div");
    el.className = "axis";
    el.textContent = n;
    return el;
  }

  cell(x, y) { return this.cells[y * SIZE + x]; }

  // A newer episode header from the poller: show it now, or after the play-through.
  offer(header) {
    if (!header) return;
    if (this.episode && header.id === this.episode.id) return;
    if (this.episode && (!this.$("follow").checked || this.timer)) {
      this.pending = header;
      return;
    }
    this.pending = null;
    this.episode = header;
    this.cache = new Map();
    const e = header;
    const timing = Object.entries(e.timing || {}).map(([k, v]) => `${k.replace(/_s$/, "")} ${Charts.fmt(v, 1)} s`);
    this.$("episode-meta").textContent =
      `${e.id} · ${e.agent.toUpperCase()} · weights v${e.weights_version} · ${e.moves} moves · ` +
      `survived ${Charts.fmt(e.total_return, 1)} s${e.terminal ? "" : " (cut at the time limit)"} · ` +
      `played in ${Charts.fmt(e.wall_time_s, 1)} s${timing.length ? ` (${timing.join(", ")})` : ""}`;
    const scrub = this.$("scrub");
    scrub.max = e.states - 1;
    const t = Math.min(Math.max(0, this.initial), e.states - 1);
    this.initial = 0;
    this.go(t);
  }

  async fetchState(t) {
    if (this.cache.has(t)) return this.cache.get(t);
    const id = this.episode.id;
    const resp = await fetch(`/api/episode?id=${encodeURIComponent(id)}&step=${t}`);
    if (resp.status === 404) { // dropped from the learner's shelf: take the newest
      this.episode = null;
      return null;
    }
    if (!resp.ok) throw new Error(`/api/episode answered ${resp.status}`);
    const doc = await resp.json();
    if (!this.episode || doc.episode.id !== this.episode.id) return null;
    this.cache.set(t, doc.step);
    return doc.step;
  }

  async go(t) {
    if (!this.episode) return;
    t = Math.min(Math.max(0, t), this.episode.states - 1);
    this.t = t;
    const state = await this.fetchState(t);
    if (state && this.t === t) this.draw(state);
    if (this.timer && t + 1 < this.episode.states) this.fetchState(t + 1).catch(() => {});
  }

  play() {
    if (!this.episode) return;
    if (this.t >= this.episode.states - 1) this.go(0);
    this.$("play").textContent = "⏸ pause";
    this.timer = setInterval(() => {
      if (!this.episode || this.t >= this.episode.states - 1) return this.stop();
      this.go(this.t + 1);
      if (this.t >= this.episode.states - 1) this.stop(); // the last state: done
    }, 250);
  }

  stop() {
    clearInterval(this.timer);
    this.timer = null;
    this.$("play").textContent = "▶ play";
    if (this.pending && this.$("follow").checked) this.offer(this.pending);
  }

  draw(s) {
    for (const c of this.cells) {
      c.className = "cell";
      c.textContent = "";
      c.style.removeProperty("--heat");
      c.title = `[${c.dataset.x}, ${c.dataset.y}]`;
    }
    this.cell(...SPAWNER).classList.add("spawner");
    for (const b of s.buildings) {
      const c = this.cell(b.x, b.y);
      c.classList.add("b-" + b.type);
      c.title = `[${b.x}, ${b.y}] ${b.type}, health ${b.health16}/16`;
      c.textContent = LETTERS[b.type];
      const bar = document.createElement("span");
      bar.className = "hp";
      bar.style.width = `${(100 * b.health16) / 16}%`;
      c.append(bar);
    }
    for (const i of s.infected) {
      const c = this.cell(i.x, i.y);
      c.classList.add("inf");
      c.style.setProperty("--heat", Math.min(1, 0.25 + Math.log2(1 + i.count) / 6).toFixed(2));
      c.textContent = i.count > 99 ? "99+" : i.count;
      c.title = `[${i.x}, ${i.y}] ${i.count} infected`;
    }
    this.cell(...s.target).classList.add("target");
    this.$("scrub").value = s.t;
    this.drawFacts(s);
    this.drawPolicy(s);
    this.root.dataset.step = s.t;
  }

  drawFacts(s) {
    const last = this.episode.states - 1;
    const facts = [
      ["state", `${s.t} / ${last}`], ["time", `${Charts.fmt(s.time_s, 1)} s`], ["gold", Charts.fmt(s.gold, 0)],
      ["target", `[${s.target.join(", ")}]`], ["infected", s.infected_total],
      ["action", s.action === null ? (this.episode.terminal ? "— (main building fell)" : "— (cut)") : ACTION_LABELS[s.action]],
    ];
    const dl = this.$("step-info");
    dl.replaceChildren(...facts.flatMap(([k, v]) => [el("dt", k), el("dd", v)]));
    dl.querySelector("dd:last-child").id = "step-action";
  }

  drawPolicy(s) {
    const box = this.$("policy");
    if (s.policy === null) {
      box.replaceChildren(el("p", s.action === null ? "final state: no move" : "no search policy (DQN plays ε-greedy on Q)", "muted"));
      return;
    }
    const rows = ACTION_LABELS.map((label, a) => {
      const row = el("div", "", "prow" + (s.valid[a] ? "" : " invalid") + (a === s.action ? " chosen" : ""));
      const bar = el("span", "", "pbar");
      bar.style.width = `${(100 * (s.policy[a] || 0)).toFixed(1)}%`;
      row.append(el("span", label, "pname"), el("span", "", "ptrack"), el("span", (s.policy[a] || 0).toFixed(2), "pval"));
      row.children[1].append(bar);
      return row;
    });
    box.replaceChildren(el("div", "search policy (the move made outlined, invalid moves grey)", "muted"), ...rows);
  }
}

function el(tag, text, cls) {
  const e = document.createElement(tag);
  if (text !== undefined && text !== "") e.textContent = text;
  if (cls) e.className = cls;
  return e;
}

window.BoardView = BoardView;
window.el = el;
