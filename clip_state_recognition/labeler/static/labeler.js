// clip-state label: the page. No build step, no dependencies.
// Times are seconds after the bag's start; intervals are sorted, disjoint [start, end) pairs.
"use strict";

(() => {
  const SVG_NS = "http://www.w3.org/2000/svg";
  const EDGE_GRAB_PX = 5;
  const THUMB_WIDTH_PX = 64;
  const $ = (selector) => document.querySelector(selector);

  const app = {
    session: null, times: [], n: 0, period: 1, t0: 0, t1: 1, tracks: new Map(),
    lanes: [], cur: 0, lane: 0, mark: null, sel: null, undo: [], redo: [], dirty: false,
    pointer: null, showAll: false, shown: new Set(), v0: 0, v1: 1,
  };

  const { normalize, union, subtract, intersect, labelAt } = window.LabelIntervals;

  // A recognizer's lane with nothing labelled is folded away when the file labels others.
  const isEmpty = (lane) => lane.in_view !== null && !lane.in_view.length && !lane.holds.length;
  function isVisible(lane) {
    return app.showAll || app.shown.has(lane.name) || !isEmpty(lane) || !app.tracks.has(lane.name);
  }
  const visibleIndices = () => app.lanes.map((lane, i) => (isVisible(lane) ? i : -1))
    .filter((i) => i >= 0);
  function selectLane(index) {
    app.lane = index;
    app.shown.add(app.lanes[index].name);
    renderLanes();
  }
  function stepLane(step) {
    const visible = visibleIndices();
    if (!visible.length) return;
    const here = Math.max(visible.indexOf(app.lane), 0);
    selectLane(visible[(here + step + visible.length) % visible.length]);
  }

  // ---------------------------------------------------------------- frames and geometry
  const frameEnd = (i) => (i + 1 < app.n ? app.times[i + 1] : app.times[app.n - 1] + app.period);
  // The timeline shows the view [v0, v1] of the bag's span [t0, t1] (zoomed with the wheel).
  const fraction = (t) => (t - app.v0) / (app.v1 - app.v0);
  const timeAt = (f) => app.v0 + Math.min(Math.max(f, 0), 1) * (app.v1 - app.v0);
  function frameAtTime(t) {
    let lo = 0, hi = app.n - 1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (app.times[mid] <= t) lo = mid; else hi = mid - 1;
    }
    return lo;
  }
  const frameAtFraction = (f) => frameAtTime(timeAt(f));
  function snapTime(t) {
    const i = frameAtTime(t);
    const before = app.times[i], after = frameEnd(i);
    return t - before < after - t ? before : after;
  }
  function trackFraction(event, element) {
    const box = element.getBoundingClientRect();
    return (event.clientX - box.left) / box.width;
  }
  function bagTime(i) {
    const ns = BigInt(app.session.start_ns) + BigInt(app.session.offsets_ns[i]);
    const second = ns / 1000000000n, rest = ns % 1000000000n;
    return `${second}.${rest.toString().padStart(9, "0")}`;
  }

  // ---------------------------------------------------------------- status and history
  function setStatus(text, kind = "") {
    const status = $("#status");
    status.textContent = text;
    status.className = kind;
  }
  function markDirty() {
    app.dirty = true;
    setStatus("unsaved changes", "warn");
  }
  const snapshot = () => JSON.stringify(app.lanes.map(
    ({ name, description, in_view, holds }) => ({ name, description, in_view, holds })));
  function restore(text) {
    app.lanes = JSON.parse(text);
    app.lane = Math.min(app.lane, Math.max(app.lanes.length - 1, 0));
  }
  function edit(change) {
    const before = snapshot();
    change();
    if (snapshot() === before) return;
    app.undo.push(before);
    app.redo = [];
    markDirty();
    renderLanes();
  }
  function undo() {
    if (!app.undo.length) { setStatus("nothing to undo"); return; }
    app.redo.push(snapshot());
    restore(app.undo.pop());
    markDirty();
    renderLanes();
  }
  function redo() {
    if (!app.redo.length) { setStatus("nothing to redo"); return; }
    app.undo.push(snapshot());
    restore(app.redo.pop());
    markDirty();
    renderLanes();
  }

  // ---------------------------------------------------------------- labelling
  function selectedSpan() {
    let a, b;
    if (app.sel) ({ a, b } = app.sel);
    else if (app.mark !== null) [a, b] = [Math.min(app.mark, app.cur), Math.max(app.mark, app.cur)];
    else [a, b] = [app.cur, app.cur];
    return [app.times[a], frameEnd(b)];
  }
  function applyLabel(kind) {
    const lane = app.lanes[app.lane];
    if (!lane) { setStatus("add a state first (the box under the lanes)", "warn"); return; }
    const span = selectedSpan();
    edit(() => {
      if (kind === "t") {
        lane.holds = union(lane.holds, [span]);
      } else if (kind === "f") {
        lane.holds = subtract(lane.holds, span);
        if (lane.in_view !== null) lane.in_view = union(lane.in_view, [span]);
      } else {
        const base = lane.in_view === null ? [[Math.min(app.t0, 0), app.t1]] : lane.in_view;
        lane.in_view = subtract(base, span);
        lane.holds = subtract(lane.holds, span);
      }
      if (lane.in_view !== null) lane.in_view = union(lane.in_view, lane.holds);
    });
    app.mark = null;
    app.sel = null;
    renderLanes();
  }
  function openMark() {
    app.mark = app.cur;
    app.sel = null;
    setStatus(`interval open at frame ${app.cur + 1}: move, then ] (or t, f, o)`);
    renderLanes();
  }
  function closeMark() {
    const start = app.mark === null ? app.cur : app.mark;
    app.sel = { a: Math.min(start, app.cur), b: Math.max(start, app.cur) };
    app.mark = null;
    setStatus(`frames ${app.sel.a + 1} to ${app.sel.b + 1}: t true, f false, o out of view`);
    renderLanes();
  }
  function addLane(name) {
    const clean = name.trim();
    if (!clean) return;
    const existing = app.lanes.findIndex((lane) => lane.name === clean);
    if (existing >= 0) { selectLane(existing); return; }
    edit(() => app.lanes.push({ name: clean, description: "", in_view: [], holds: [] }));
    app.lane = app.lanes.length - 1;
    renderLanes();
  }

  // ---------------------------------------------------------------- recognizers
  function laneStats(lane) {
    const track = app.tracks.get(lane.name);
    if (!track) return null;
    const counts = { tp: 0, tn: 0, fp: 0, fn: 0, wrong: [] };
    for (let i = 0; i < app.n; i += 1) {
      const decided = track.decided[i];
      const label = labelAt(lane, app.times[i]);
      if (label === null || track.margins[i] === null) continue;
      if (decided === null) { counts.wrong.push(i); if (label > 0) counts.fn += 1; else counts.fp += 1; continue; }
      if (label > 0) { if (decided) counts.tp += 1; else { counts.fn += 1; counts.wrong.push(i); } }
      else if (decided) { counts.fp += 1; counts.wrong.push(i); } else counts.tn += 1;
    }
    return counts;
  }
  function runs(indices) {
    const out = [];
    for (const i of indices) {
      const last = out[out.length - 1];
      if (last && last[1] === i - 1) last[1] = i; else out.push([i, i]);
    }
    return out;
  }
  function changeKey(lane, i) {
    const track = app.tracks.get(lane.name);
    return `${labelAt(lane, app.times[i])}/${track ? track.decided[i] : ""}`;
  }
  function jumpChange(direction) {
    const lane = app.lanes[app.lane];
    if (!lane) return;
    let i = app.cur;
    if (direction > 0) {
      const here = changeKey(lane, i);
      while (i < app.n - 1 && changeKey(lane, i) === here) i += 1;
      if (changeKey(lane, i) === here) { setStatus("no change after this frame"); return; }
    } else {
      i = Math.max(i - 1, 0);
      const here = changeKey(lane, i);
      while (i > 0 && changeKey(lane, i - 1) === here) i -= 1;
    }
    goTo(i);
  }

  // ---------------------------------------------------------------- drawing
  function svg(tag, attributes = {}) {
    const element = document.createElementNS(SVG_NS, tag);
    for (const [key, value] of Object.entries(attributes)) element.setAttribute(key, value);
    return element;
  }
  function rect(t0, t1, className, extra = {}) {
    return svg("rect", { x: t0, y: 0, width: Math.max(t1 - t0, 0), height: 100,
      class: className, ...extra });
  }
  function marginLines(track) {
    const group = svg("g", { class: "margins" });
    const values = track.margins.filter((m) => m !== null).map(Math.abs);
    const scale = Math.max(...values, 1e-12);
    group.appendChild(svg("line", { x1: app.t0, x2: app.t1, y1: 50, y2: 50, class: "zero" }));
    let points = [];
    const flush = () => {
      if (points.length) group.appendChild(svg("polyline", { points: points.join(" "), class: "margin" }));
      points = [];
    };
    for (let i = 0; i < app.n; i += 1) {
      const m = track.margins[i];
      if (m === null) { flush(); continue; }
      const t = (app.times[i] + frameEnd(i)) / 2;
      points.push(`${t},${(50 - 42 * m / scale).toFixed(2)}`);
    }
    flush();
    const gates = track.gate_margins || [];
    const gateValues = gates.filter((m) => m !== null).map(Math.abs);
    if (gateValues.length) {
      // the view gate's margin, dashed, on its own scale (above the middle line: in view)
      const gateScale = Math.max(...gateValues, 1e-12);
      for (let i = 0; i < app.n; i += 1) {
        const m = gates[i];
        if (m === null) {
          if (points.length) group.appendChild(svg("polyline", { points: points.join(" "), class: "gate-margin" }));
          points = [];
          continue;
        }
        const t = (app.times[i] + frameEnd(i)) / 2;
        points.push(`${t},${(50 - 42 * m / gateScale).toFixed(2)}`);
      }
      if (points.length) group.appendChild(svg("polyline", { points: points.join(" "), class: "gate-margin" }));
      points = [];
    }
    return group;
  }
  function laneSvg(lane, index) {
    const root = svg("svg", { viewBox: `${app.v0} 0 ${app.v1 - app.v0} 100`,
      preserveAspectRatio: "none", class: "lane-svg" });
    const views = lane.in_view === null ? [[app.t0, app.t1]] : lane.in_view;
    for (const [s, e] of views) root.appendChild(rect(s, e, "inview"));
    for (const [s, e] of lane.holds) root.appendChild(rect(s, e, "holds"));
    const track = app.tracks.get(lane.name);
    if (track) {
      root.appendChild(marginLines(track));
      for (const [a, b] of runs(laneStats(lane).wrong)) {
        root.appendChild(svg("rect", { x: app.times[a], y: 0, width: frameEnd(b) - app.times[a],
          height: 100, class: "disagree-band" }));
        root.appendChild(svg("rect", { x: app.times[a], y: 78, width: frameEnd(b) - app.times[a],
          height: 22, class: "disagree", "data-first": a, "data-last": b }));
      }
    }
    if (index === app.lane && (app.sel || app.mark !== null)) {
      const [s, e] = selectedSpan();
      root.appendChild(rect(s, e, app.sel ? "sel" : "sel open"));
    }
    return root;
  }
  function renderLanes() {
    const holder = $("#lanes");
    holder.replaceChildren();
    const visible = visibleIndices();
    if (visible.length && !visible.includes(app.lane)) app.lane = visible[0];
    visible.forEach((index, position) => {
      const lane = app.lanes[index];
      const row = document.createElement("div");
      row.className = `row lane${index === app.lane ? " selected" : ""}`;
      row.dataset.state = lane.name;
      row.dataset.index = String(index);
      const name = document.createElement("div");
      name.className = "lane-name";
      name.title = lane.description || lane.name;
      name.innerHTML = `<span class="key">${position < 9 ? position + 1 : ""}</span>`;
      name.append(lane.name);
      name.addEventListener("mousedown", () => selectLane(index));
      const track = document.createElement("div");
      track.className = "track";
      track.appendChild(laneSvg(lane, index));
      track.addEventListener("mousedown", (event) => startLanePointer(event, index, track));
      track.addEventListener("mousemove", (event) => hoverEdge(event, index, track));
      row.append(name, track);
      holder.appendChild(row);
    });
    const folded = app.lanes.length - visible.length;
    const toggle = $("#fold");
    toggle.hidden = folded === 0 && !app.showAll;
    toggle.textContent = app.showAll ? "fold recognizers without labels"
      : `show ${folded} recognizer${folded === 1 ? "" : "s"} without labels`;
    renderAccuracy();
    renderNow();
    placeCursor();
  }
  function renderAccuracy() {
    const rows = app.lanes.map((lane) => [lane, laneStats(lane)])
      .filter(([lane, s]) => s && !isEmpty(lane));
    $("#accuracy-box").hidden = app.tracks.size === 0;
    const table = $("#accuracy");
    const head = "<tr><th>state</th><th>frames</th><th>correct</th><th>accuracy</th>" +
      "<th>FP</th><th>FN</th></tr>";
    const accuracies = [];
    const body = rows.map(([lane, s]) => {
      const frames = s.tp + s.tn + s.fp + s.fn;
      const accuracy = frames ? (100 * (s.tp + s.tn)) / frames : null;
      if (accuracy !== null) accuracies.push(accuracy);
      const shown = accuracy === null ? "&ndash;" : `${accuracy.toFixed(1)}%`;
      return `<tr data-state="${escapeHtml(lane.name)}"><td>${escapeHtml(lane.name)}</td>` +
        `<td>${frames}</td><td>${s.tp + s.tn}</td><td class="acc">${shown}</td>` +
        `<td>${s.fp}</td><td>${s.fn}</td></tr>`;
    }).join("");
    const mean = accuracies.length
      ? `<tr class="mean"><td>mean</td><td></td><td></td><td class="acc">${
        (accuracies.reduce((x, y) => x + y, 0) / accuracies.length).toFixed(1)}%</td><td></td><td></td></tr>`
      : "";
    const unlabelled = app.tracks.size && !rows.length
      ? "<tr><td colspan=6 class=muted>label a state to score its recognizer</td></tr>" : "";
    table.innerHTML = head + body + mean + unlabelled;
  }
  function escapeHtml(text) {
    return String(text).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
  }
  function renderNow() {
    const t = app.times[app.cur];
    const rows = app.lanes.filter(isVisible).map((lane) => {
      const label = labelAt(lane, t);
      const text = label === null ? "out of view" : label > 0 ? "true" : "false";
      const klass = label === null ? "out" : label > 0 ? "holds" : "inview";
      const track = app.tracks.get(lane.name);
      let decided = "";
      if (track && track.margins[app.cur] !== null) {
        const m = track.margins[app.cur];
        const state = track.decided[app.cur];
        const wrong = label !== null && state !== label > 0;
        const gate = (track.gate_margins || [])[app.cur];
        const held = gate !== undefined && gate !== null && gate <= 0;
        const shown = state === null ? "unknown" : state ? "true" : "false";
        const gateText = gate === undefined || gate === null ? ""
          : ` <span class="muted">gate ${gate >= 0 ? "+" : ""}${gate.toFixed(4)}</span>`;
        decided = `<td class="${wrong ? "wrong" : ""}">${shown}${held ? " (held)" : ""}` +
          ` <span class="muted">(${m >= 0 ? "+" : ""}${m.toFixed(4)})</span>${gateText}</td>`;
      } else decided = "<td></td>";
      return `<tr><td>${escapeHtml(lane.name)}</td><td><span class="swatch ${klass}"></span>${text}</td>${decided}</tr>`;
    }).join("");
    $("#now-table").innerHTML = app.lanes.length
      ? `<tr><th>state</th><th>label</th><th>${app.tracks.size ? "recognizer" : ""}</th></tr>${rows}`
      : "<tr><td class=muted>no state yet: type a name in the box under the timeline</td></tr>";
  }
  function placeCursor() {
    const strip = $("#strip");
    const box = strip.getBoundingClientRect(), outer = $("#timeline").getBoundingClientRect();
    const f = (fraction(app.times[app.cur]) + fraction(frameEnd(app.cur))) / 2;
    const lanes = $("#lanes").getBoundingClientRect();
    const cursor = $("#cursor");
    cursor.hidden = f < 0 || f > 1;
    cursor.style.left = `${box.left - outer.left + f * box.width}px`;
    cursor.style.top = `${box.top - outer.top}px`;
    cursor.style.height = `${Math.max(lanes.bottom, box.bottom) - box.top}px`;
  }
  function renderRuler() {
    const ruler = $("#ruler");
    ruler.replaceChildren();
    const span = app.v1 - app.v0, width = ruler.getBoundingClientRect().width || 1;
    const steps = [0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 1800, 3600];
    const step = steps.find((s) => (s / span) * width >= 56) || 3600;
    for (let t = Math.ceil(app.v0 / step) * step; t < app.v1; t += step) {
      const tick = document.createElement("span");
      tick.className = "tick";
      tick.style.left = `${fraction(t) * 100}%`;
      tick.textContent = step >= 60 ? `${Math.floor(t / 60)}:${String(Math.round(t % 60)).padStart(2, "0")}` : `${t}s`;
      ruler.appendChild(tick);
    }
  }
  function renderStrip() {
    const strip = $("#strip");
    strip.replaceChildren();
    const width = strip.getBoundingClientRect().width || 1;
    const count = Math.max(1, Math.min(app.n, Math.floor(width / THUMB_WIDTH_PX)));
    for (let k = 0; k < count; k += 1) {
      const image = document.createElement("img");
      image.loading = "lazy";
      image.alt = "";
      image.draggable = false;
      image.style.left = `${(k / count) * 100}%`;
      image.style.width = `${100 / count}%`;
      image.src = `/api/thumb/${frameAtFraction((k + 0.5) / count)}`;
      strip.appendChild(image);
    }
  }
  let frameTimer = null;
  function showFrame() {
    const i = app.cur;
    $("#frame-index").textContent = `frame ${i + 1} / ${app.n}`;
    $("#frame-time").textContent = `t = ${app.times[i].toFixed(3)} s`;
    $("#bag-time").textContent = `bag time ${bagTime(i)} s`;
    clearTimeout(frameTimer);
    frameTimer = setTimeout(() => { $("#frame").src = `/api/frame/${i}`; }, 15);
  }
  function goTo(i) {
    app.cur = Math.min(Math.max(i, 0), app.n - 1);
    if (!app.pointer) follow(app.cur);
    showFrame();
    renderNow();
    placeCursor();
    if (app.mark !== null) renderLanes();
  }

  // ---------------------------------------------------------------- zoom
  function setView(v0, span) {
    const full = app.t1 - app.t0;
    const width = Math.min(Math.max(span, Math.min(20 * app.period, full)), full);
    const start = Math.min(Math.max(v0, app.t0), app.t1 - width);
    if (start === app.v0 && start + width === app.v1) return;
    app.v0 = start;
    app.v1 = start + width;
    renderRuler();
    renderStrip();
    renderLanes();
  }
  function zoom(factor, anchor) {
    const f = (anchor - app.v0) / (app.v1 - app.v0);
    const span = (app.v1 - app.v0) * factor;
    setView(anchor - f * span, span);
  }
  function follow(i) {
    const t = app.times[i], span = app.v1 - app.v0;
    if (t < app.v0) setView(t - span * 0.1, span);
    else if (frameEnd(i) > app.v1) setView(frameEnd(i) - span * 0.9, span);
  }
  function onWheel(event) {
    event.preventDefault();
    const strip = $("#strip");
    if (event.shiftKey || Math.abs(event.deltaX) > Math.abs(event.deltaY)) {
      const delta = event.shiftKey ? event.deltaY : event.deltaX;
      const span = app.v1 - app.v0;
      setView(app.v0 + (delta / strip.getBoundingClientRect().width) * span, span);
      return;
    }
    zoom(event.deltaY > 0 ? 1.25 : 0.8, timeAt(trackFraction(event, strip)));
  }

  // ---------------------------------------------------------------- pointer
  function laneTrack(index) {
    const row = [...$("#lanes").children].find((item) => Number(item.dataset.index) === index);
    return row.querySelector(".track");
  }
  function edgeAt(event, index, track) {
    const lane = app.lanes[index];
    const f = trackFraction(event, track);
    const width = track.getBoundingClientRect().width;
    let best = null;
    const lists = lane.in_view === null ? ["holds"] : ["in_view", "holds"];
    for (const kind of lists) {
      for (const pair of lane[kind]) {
        for (const value of pair) {
          const distance = Math.abs(fraction(value) - f) * width;
          if (distance <= EDGE_GRAB_PX && (!best || distance < best.distance)) best = { value, distance };
        }
      }
    }
    if (!best) return null;
    const kinds = lists.filter((kind) => lane[kind].some((pair) => pair.includes(best.value)));
    return { value: best.value, kinds };
  }
  function hoverEdge(event, index, track) {
    if (app.pointer) return;
    track.style.cursor = edgeAt(event, index, track) ? "ew-resize" : "crosshair";
  }
  function startLanePointer(event, index, track) {
    if (event.button !== 0) return;
    event.preventDefault();
    app.lane = index;
    const edge = edgeAt(event, index, track);
    if (edge) {
      const lane = app.lanes[index];
      app.pointer = { mode: "edge", index, edge, before: snapshot(),
        original: { in_view: lane.in_view, holds: lane.holds } };
    } else {
      const start = frameAtFraction(trackFraction(event, track));
      app.mark = null;
      app.sel = { a: start, b: start };
      app.pointer = { mode: "select", index, start };
      goTo(start);
    }
    renderLanes();
  }
  function moveBoundary(list, from, to) {
    return normalize(list.map(([s, e]) => [s === from ? to : s, e === from ? to : e]));
  }
  function pointerMove(event) {
    const p = app.pointer;
    if (!p) return;
    const track = p.mode === "scrub" ? p.track : laneTrack(p.index);
    const f = trackFraction(event, track);
    if (p.mode === "scrub") { goTo(frameAtFraction(f)); return; }
    if (p.mode === "select") {
      const here = frameAtFraction(f);
      app.sel = { a: Math.min(p.start, here), b: Math.max(p.start, here) };
      goTo(here);
      renderLanes();
      return;
    }
    const lane = app.lanes[p.index];
    const to = snapTime(timeAt(f));
    let inView = p.original.in_view, holds = p.original.holds;
    if (p.edge.kinds.includes("in_view")) inView = moveBoundary(inView, p.edge.value, to);
    if (p.edge.kinds.includes("holds")) holds = moveBoundary(holds, p.edge.value, to);
    if (inView !== null) {
      if (p.edge.kinds.includes("in_view")) holds = intersect(holds, inView);
      inView = union(inView, holds);
    }
    lane.in_view = inView;
    lane.holds = holds;
    renderLanes();
  }
  function pointerUp() {
    const p = app.pointer;
    app.pointer = null;
    if (!p) return;
    if (p.mode === "select" && app.sel && app.sel.a === app.sel.b) { app.sel = null; renderLanes(); }
    if (p.mode === "edge" && snapshot() !== p.before) {
      app.undo.push(p.before);
      app.redo = [];
      markDirty();
    }
  }
  function startScrub(event, element) {
    if (event.button !== 0) return;
    event.preventDefault();
    app.pointer = { mode: "scrub", track: element };
    goTo(frameAtFraction(trackFraction(event, element)));
  }
  function preview(event) {
    const strip = $("#strip"), box = $("#preview");
    const i = frameAtFraction(trackFraction(event, strip));
    box.hidden = false;
    const image = box.querySelector("img");
    if (image.dataset.frame !== String(i)) {
      image.dataset.frame = String(i);
      image.src = `/api/thumb/${i}`;
    }
    box.querySelector("span").textContent = `${app.times[i].toFixed(2)} s`;
    const stripBox = strip.getBoundingClientRect();
    box.style.left = `${Math.min(Math.max(event.clientX - 90, 4), window.innerWidth - 184)}px`;
    box.style.top = `${stripBox.top + window.scrollY - 150}px`;
  }

  // ---------------------------------------------------------------- keys
  function onKey(event) {
    if (event.target instanceof HTMLInputElement) return;
    const ctrl = event.ctrlKey || event.metaKey;
    const key = event.key;
    let handled = true;
    if (ctrl && (key === "s" || key === "S")) save();
    else if (ctrl && (key === "y" || ((key === "z" || key === "Z") && event.shiftKey))) redo();
    else if (ctrl && key === "z") undo();
    else if (ctrl || event.altKey) handled = false;
    else if (key === "ArrowRight") goTo(app.cur + (event.shiftKey ? 10 : 1));
    else if (key === "ArrowLeft") goTo(app.cur - (event.shiftKey ? 10 : 1));
    else if (key === "Home") goTo(0);
    else if (key === "End") goTo(app.n - 1);
    else if (key === "PageDown") jumpChange(1);
    else if (key === "PageUp") jumpChange(-1);
    else if (key === "ArrowDown") stepLane(1);
    else if (key === "ArrowUp") stepLane(-1);
    else if (/^[1-9]$/.test(key) && Number(key) <= visibleIndices().length) {
      selectLane(visibleIndices()[Number(key) - 1]);
    } else if (key === "[") openMark();
    else if (key === "]") closeMark();
    else if (key === "t" || key === "f" || key === "o") applyLabel(key);
    else if (key === "u") undo();
    else if (key === "Escape") { app.mark = null; app.sel = null; renderLanes(); }
    else if (key === "+" || key === "=") zoom(0.5, app.times[app.cur]);
    else if (key === "-") zoom(2, app.times[app.cur]);
    else if (key === "0") setView(app.t0, app.t1 - app.t0);
    else handled = false;
    if (handled) event.preventDefault();
  }

  // ---------------------------------------------------------------- server
  async function save() {
    const body = JSON.stringify({ states: app.lanes.map(
      ({ name, description, in_view, holds }) => ({ name, description, in_view, holds })) });
    setStatus("saving ...");
    try {
      const answer = await fetch("/api/labels", { method: "POST", body,
        headers: { "Content-Type": "application/json" } });
      const result = await answer.json();
      if (!answer.ok) { setStatus(`not saved: ${result.error}`, "error"); return; }
      app.dirty = false;
      const backup = result.backup ? ` (earlier file kept as ${result.backup})` : "";
      const count = result.states.length;
      setStatus(`saved ${count} state${count === 1 ? "" : "s"} to ${result.path}${backup}`, "ok");
    } catch (error) {
      setStatus(`not saved: the server cannot be reached (${error.message})`, "error");
    }
  }
  async function load() {
    const answer = await fetch("/api/session");
    const session = await answer.json();
    if (!answer.ok) { setStatus(session.error, "error"); return; }
    app.session = session;
    app.times = session.times;
    app.n = session.times.length;
    const gaps = app.times.slice(1).map((t, i) => t - app.times[i]).sort((a, b) => a - b);
    app.period = gaps.length ? gaps[gaps.length >> 1] || 0.1 : 0.1;
    app.t0 = app.times[0];
    app.t1 = app.times[app.n - 1] + app.period;
    app.v0 = app.t0;
    app.v1 = app.t1;
    app.tracks = new Map(session.recognizers.map((track) => [track.name, track]));
    const lanes = session.labels.states.map((state) => ({ ...state }));
    for (const track of session.recognizers) {
      if (!lanes.some((lane) => lane.name === track.name)) {
        lanes.push({ name: track.name, description: "", in_view: [], holds: [] });
      }
    }
    app.lanes = lanes;
    const labelled = lanes.some((lane) => app.tracks.has(lane.name) && !isEmpty(lane));
    app.shown = new Set(labelled ? [] : lanes.map((lane) => lane.name));
    app.undo = [];
    app.redo = [];
    app.mark = null;
    app.sel = null;
    app.dirty = false;
    app.lane = Math.min(app.lane, Math.max(lanes.length - 1, 0));
    const model = session.model ? ` · recognizers on ${session.model}` : "";
    $("#bag-name").textContent = `${session.bag} · ${session.topic} · ${app.n} frames${model}`;
    document.title = `${session.bag} · clip-state label`;
    if (session.labels_error) setStatus(`${session.labels_error}; saving replaces it (a backup is kept)`, "error");
    else {
      const file = session.labels_path.split("/").pop();
      setStatus(session.labels_exists ? `labels from ${file}` : `new labels: Save writes ${file}`);
    }
    $("#status").title = session.labels_path;
    renderRuler();
    renderStrip();
    renderLanes();
    goTo(Math.min(app.cur, app.n - 1));
  }

  function start() {
    document.addEventListener("keydown", onKey);
    document.addEventListener("mousemove", pointerMove);
    document.addEventListener("mouseup", pointerUp);
    $("#strip").addEventListener("mousedown", (event) => startScrub(event, $("#strip")));
    $("#ruler").addEventListener("mousedown", (event) => startScrub(event, $("#ruler")));
    $("#strip").addEventListener("mousemove", preview);
    $("#timeline").addEventListener("wheel", onWheel, { passive: false });
    $("#strip").addEventListener("mouseleave", () => { $("#preview").hidden = true; });
    $("#save").addEventListener("click", save);
    $("#fold").addEventListener("click", () => { app.showAll = !app.showAll; renderLanes(); });
    $("#undo").addEventListener("click", undo);
    $("#redo").addEventListener("click", redo);
    $("#reload").addEventListener("click", () => {
      if (!app.dirty || window.confirm("Discard the unsaved changes and read the file again?")) load();
    });
    $("#new-state").addEventListener("keydown", (event) => {
      if (event.key === "Enter") {
        addLane(event.target.value);
        event.target.value = "";
        event.target.blur();
      } else if (event.key === "Escape") event.target.blur();
    });
    let resizeTimer = null;
    window.addEventListener("resize", () => {
      clearTimeout(resizeTimer);
      resizeTimer = setTimeout(() => { renderRuler(); renderStrip(); placeCursor(); }, 100);
    });
    window.addEventListener("beforeunload", (event) => {
      if (app.dirty) { event.preventDefault(); event.returnValue = ""; }
    });
    load().catch((error) => setStatus(`the page could not load: ${error.message}`, "error"));
  }
  start();
})();
