// The dashboard's charts: SVG drawn from GET /v1/dashboard/policies/{name}, refreshed by polling.
// No library and no build step: this file is the whole client. Each chart's <svg> gets
// data-points (how many points it drew) and data-last (its last value), which the browser test
// compares with the API.
"use strict";

(function () {
  const NS = "http://www.w3.org/2000/svg";
  const W = 640, H = 220, PAD = { left: 52, right: 12, top: 12, bottom: 30 };

  function el(name, attrs, parent) {
    const node = document.createElementNS(NS, name);
    for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, String(v));
    if (parent) parent.appendChild(node);
    return node;
  }

  function text(parent, x, y, content, cls, anchor) {
    const t = el("text", { x: x, y: y, class: cls || "tick", "text-anchor": anchor || "middle" }, parent);
    t.textContent = content;
    return t;
  }

  // Per mille rounded half up with integers: the same digits as the server's template.
  function percent(accepted, decisions) {
    if (!decisions) return "-";
    const pm = Math.floor((2000 * accepted + decisions) / (2 * decisions));
    return Math.floor(pm / 10) + "." + (pm % 10) + "%";
  }

  function latency(last) {
    return last && last.seconds !== null ? (1000 * last.seconds).toFixed(1) + " ms" : "-";
  }

  function niceTicks(lo, hi, n) {
    if (hi === lo) { hi = lo + 1; }
    const raw = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 5, 10].map(function (m) { return m * mag; }).find(function (s) { return s >= raw; });
    const ticks = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) ticks.push(+v.toFixed(10));
    return ticks;
  }

  // A frame with axes: returns the scales. xs are batch numbers, the y range is [ylo, yhi].
  function frame(svg, xlo, xhi, ylo, yhi, yfmt) {
    while (svg.firstChild) svg.removeChild(svg.firstChild);
    if (xhi === xlo) { xhi = xlo + 1; }
    if (yhi === ylo) { yhi = ylo + 1; }
    const sx = function (x) { return PAD.left + (x - xlo) / (xhi - xlo) * (W - PAD.left - PAD.right); };
    const sy = function (y) { return H - PAD.bottom - (y - ylo) / (yhi - ylo) * (H - PAD.top - PAD.bottom); };
    const axes = el("g", { class: "axes" }, svg);
    for (const t of niceTicks(ylo, yhi, 4)) {
      el("line", { x1: PAD.left, x2: W - PAD.right, y1: sy(t), y2: sy(t), class: "grid" }, axes);
      text(axes, PAD.left - 6, sy(t) + 4, yfmt ? yfmt(t) : String(t), "tick", "end");
    }
    for (const t of niceTicks(xlo, xhi, 6)) {
      if (t < xlo || t > xhi) continue;
      text(axes, sx(t), H - PAD.bottom + 16, String(t));
    }
    text(axes, W - PAD.right, H - 4, "batch", "axis-label", "end");
    el("line", { x1: PAD.left, x2: PAD.left, y1: PAD.top, y2: H - PAD.bottom, class: "axis" }, axes);
    el("line", { x1: PAD.left, x2: W - PAD.right, y1: H - PAD.bottom, y2: H - PAD.bottom, class: "axis" }, axes);
    return { sx: sx, sy: sy };
  }

  function empty(svg, message) {
    while (svg.firstChild) svg.removeChild(svg.firstChild);
    text(svg, W / 2, H / 2, message, "empty");
    svg.dataset.points = "0";
    svg.dataset.last = "";
  }

  function polyline(svg, s, xs, ys, cls, step) {
    const pts = [];
    xs.forEach(function (x, i) {
      if (step && i > 0) pts.push(s.sx(x) + "," + s.sy(ys[i - 1]));
      pts.push(s.sx(x) + "," + s.sy(ys[i]));
    });
    el("polyline", { points: pts.join(" "), class: cls }, svg);
  }

  function tip(node, b, lines) {
    const range = b.first_batch === b.last_batch ? "batch " + b.first_batch
      : "batches " + b.first_batch + "-" + b.last_batch;
    el("title", {}, node).textContent = [range].concat(lines).join("\n");
  }

  function lineChart(svg, series, value, opts) {
    if (!series.length) return empty(svg, "no decide batch yet");
    const xs = series.map(function (b) { return b.last_batch; });
    const ys = series.map(value);
    const lo = opts.ylo !== undefined ? opts.ylo : Math.min(0, Math.min.apply(null, ys));
    const hi = opts.yhi !== undefined ? opts.yhi : Math.max(0, Math.max.apply(null, ys));
    const s = frame(svg, series[0].first_batch, xs[xs.length - 1], lo, hi, opts.yfmt);
    polyline(svg, s, xs, ys, opts.cls || "line", opts.step);
    const hits = el("g", { class: "hits" }, svg);
    series.forEach(function (b, i) {
      tip(el("circle", { cx: s.sx(xs[i]), cy: s.sy(ys[i]), r: 3, class: "hit" }, hits), b,
        [opts.label + ": " + (opts.fmt ? opts.fmt(ys[i]) : ys[i])]);
    });
    svg.dataset.points = String(series.length);
    svg.dataset.last = String(ys[ys.length - 1]);
    return s;
  }

  function barWidth(s, series) {
    const span = s.sx(series[series.length - 1].last_batch) - s.sx(series[0].first_batch);
    return Math.max(1, span / series.length * 0.8);
  }

  function drawReward(svg, series) {
    lineChart(svg, series, function (b) { return b.cumulative_reward; }, { label: "cumulative reward" });
  }

  function drawAccept(svg, series) {
    const pct = function (v) { return Math.round(100 * v) + "%"; };
    const s = lineChart(svg, series, function (b) { return b.accept_rate; },
      { label: "accept rate", ylo: 0, yhi: 1, yfmt: pct, fmt: function (v) { return (100 * v).toFixed(1) + "%"; } });
    if (!s) return;
    const marks = el("g", { class: "explore" }, svg);
    let n = 0;
    for (const b of series) {
      if (!b.exploratory) continue;
      n += b.exploratory;
      const y = b.exploratory / b.decisions;
      tip(el("path", { d: "M" + s.sx(b.last_batch) + "," + (s.sy(y) - 5) + " l4,8 l-8,0 z", class: "explore-mark" }, marks),
        b, ["exploratory accepts: " + b.exploratory + " of " + b.decisions]);
    }
    svg.dataset.exploratory = String(n);
  }

  function stacked(svg, series, parts, ymax) {
    if (!series.length) return empty(svg, "no decide batch yet");
    const s = frame(svg, series[0].first_batch, series[series.length - 1].last_batch, 0, ymax);
    const w = barWidth(s, series);
    const bars = el("g", { class: "bars" }, svg);
    for (const b of series) {
      let base = 0;
      const x = s.sx(b.last_batch) - w / 2;
      for (const [key, cls] of parts) {
        const v = b[key];
        if (!v) continue;
        tip(el("rect", { x: x, y: s.sy(base + v), width: w, height: s.sy(base) - s.sy(base + v), class: cls }, bars),
          b, [key + ": " + v]);
        base += v;
      }
    }
    svg.dataset.points = String(series.length);
    return s;
  }

  function drawOutcomes(svg, series) {
    const ymax = Math.max.apply(null, series.map(function (b) { return b.accepted; }).concat([1]));
    stacked(svg, series, [["repaid", "repaid"], ["defaulted", "defaulted"], ["pending", "pending"], ["expired", "expired"]], ymax);
    const sum = function (key) { return series.reduce(function (a, b) { return a + b[key]; }, 0); };
    svg.dataset.outcomes = String(sum("outcomes"));
    svg.dataset.pending = String(sum("pending"));
  }

  function drawPseudo(svg, series) {
    const ymax = Math.max.apply(null, series.map(function (b) { return b.pseudo_labelled; }).concat([1]));
    const s = stacked(svg, series, [["pseudo_labelled", "pseudo"]], ymax);
    if (!s) return;
    const w = barWidth(s, series) * 0.5;
    const lent = el("g", { class: "bars" }, svg);
    for (const b of series) {
      if (!b.pseudo_accepted) continue;
      tip(el("rect", { x: s.sx(b.last_batch) - w / 2, y: s.sy(b.pseudo_accepted), width: w,
        height: s.sy(0) - s.sy(b.pseudo_accepted), class: "lent" }, lent), b,
        ["pseudo-labelled: " + b.pseudo_labelled, "lent to: " + b.pseudo_accepted]);
    }
    const sum = function (key) { return series.reduce(function (a, b) { return a + b[key]; }, 0); };
    svg.dataset.pseudoLabelled = String(sum("pseudo_labelled"));
    svg.dataset.pseudoAccepted = String(sum("pseudo_accepted"));
  }

  function drawAges(svg, ages) {
    while (svg.firstChild) svg.removeChild(svg.firstChild);
    const ymax = Math.max.apply(null, ages.map(function (a) { return a.count; }).concat([1]));
    const sy = function (y) { return H - PAD.bottom - y / ymax * (H - PAD.top - PAD.bottom); };
    const slot = (W - PAD.left - PAD.right) / ages.length;
    for (const t of niceTicks(0, ymax, 4)) {
      el("line", { x1: PAD.left, x2: W - PAD.right, y1: sy(t), y2: sy(t), class: "grid" }, svg);
      text(svg, PAD.left - 6, sy(t) + 4, String(t), "tick", "end");
    }
    ages.forEach(function (a, i) {
      const x = PAD.left + i * slot;
      el("title", {}, el("rect", { x: x + slot * 0.15, y: sy(a.count), width: slot * 0.7, height: sy(0) - sy(a.count), class: "pending" }, svg))
        .textContent = a.label + ": " + a.count + " pending";
      text(svg, x + slot / 2, H - PAD.bottom + 16, a.label);
      text(svg, x + slot / 2, sy(a.count) - 4, String(a.count), "bar-label");
    });
    svg.dataset.points = String(ages.length);
    svg.dataset.pending = String(ages.reduce(function (s, a) { return s + a.count; }, 0));
  }

  function setField(name, value) {
    for (const node of document.querySelectorAll('[data-field="' + name + '"]')) node.textContent = String(value);
  }

  function render(dash) {
    const st = dash.stats;
    for (const key of Object.keys(st)) setField("stats." + key, st[key]);
    setField("accept_rate", percent(st.accepted, st.decisions));
    setField("batches", dash.batches);
    setField("series.length", dash.series.length);
    setField("last_decide.seconds", latency(dash.last_decide));
    const chart = function (id) { return document.getElementById(id); };
    drawReward(chart("chart-reward"), dash.series);
    drawAccept(chart("chart-accept"), dash.series);
    drawOutcomes(chart("chart-outcomes"), dash.series);
    drawAges(chart("chart-pending-age"), dash.pending_by_age);
    lineChart(chart("chart-model"), dash.series, function (b) { return b.model_version; },
      { label: "model version", ylo: 0, step: true, cls: "line model" });
    if (chart("chart-pseudo")) drawPseudo(chart("chart-pseudo"), dash.series);
  }

  function renderList(overview) {
    for (const p of overview.policies) {
      const row = document.querySelector('#policy-list tr[data-policy="' + CSS.escape(p.name) + '"]');
      if (!row) continue;  // a new policy: listed at the next page load
      const cells = {
        decisions: p.stats.decisions, accept_rate: percent(p.stats.accepted, p.stats.decisions),
        outcomes: p.stats.outcomes, pending: p.stats.pending, reward: p.stats.reward,
        model_version: p.stats.model_version, latency: latency(p.last_decide),
      };
      for (const [col, v] of Object.entries(cells)) {
        const cell = row.querySelector('[data-col="' + col + '"]');
        if (cell) cell.textContent = String(v);
      }
    }
  }

  async function poll(section) {
    const name = section.dataset.policy;
    try {
      const [dash, overview] = await Promise.all([
        fetch("/v1/dashboard/policies/" + encodeURIComponent(name), { credentials: "same-origin" }),
        fetch("/v1/dashboard", { credentials: "same-origin" }),
      ]);
      if (dash.status === 401 || overview.status === 401) {
        window.location.assign("/dashboard/login");
        return;
      }
      if (dash.ok) render(await dash.json());
      if (overview.ok) renderList(await overview.json());
      document.getElementById("updated").textContent = new Date().toISOString();
    } catch (e) {
      // the server is restarting or unreachable: keep the last figures, try again later
      document.getElementById("updated").textContent = "(server unreachable, retrying)";
    }
  }

  function start() {
    const section = document.getElementById("policy");
    const data = document.getElementById("dashboard-data");
    if (section && data) {
      render(JSON.parse(data.textContent));
      const every = 1000 * Number(section.dataset.refresh || 5);
      window.setInterval(function () { poll(section); }, every);
    }
    document.body.dataset.rendered = "1";
    if (window.performance && performance.mark) performance.mark("dashboard-rendered");
  }

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", start);
  else start();
})();
