// The handover labeller: one frame at a time, labels saved on every key press.
// Only the current frame and a few filmstrip neighbours are fetched; the timeline is coloured cells.
"use strict";

const FILMSTRIP_RADIUS = 4;
const LABEL_NAMES = { 1: "handover", 0: "not handover", null: "unset" };
const state = {
  frames: [],         // [{key, video, frame, image, label}] in video, frame order
  videoStart: {},     // video -> index of its first frame
  videoRows: {},      // video -> row element
  cells: [],          // cell element per frame index
  current: 0,
  anchor: null,       // the other end of a shift-selection, or null
  marked: new Set(),  // frame indices with current/selected classes
  skeleton: [],
  hasDetections: false,
  details: new Map(), // key -> detections, small cache
  unsent: new Map(),  // key -> label changed here but not sent yet
  inFlight: false,
  images: new Map(),  // url -> Image, for the current frame and its neighbours
};

const $ = (id) => document.getElementById(id);
const labelClass = (label) => (label === null ? "label-u" : `label-${label}`);

async function api(path, options = {}) {
  const response = await fetch(path, options);
  const body = await response.json().catch(() => ({ error: `HTTP ${response.status}` }));
  if (!response.ok) throw new Error(body.error || `HTTP ${response.status}`);
  return body;
}

async function load() {
  const data = await api("/api/frames");
  state.frames = data.frames;
  state.skeleton = data.skeleton;
  state.hasDetections = data.has_detections;
  document.title = `${data.title} · handover labeller`;
  $("title").textContent = `${data.title}`;
  $("title").title = `labels saved to ${data.saves_to}`;
  buildTimeline();
  const firstUnlabelled = state.frames.findIndex((f) => f.label === null);
  state.current = firstUnlabelled >= 0 ? firstUnlabelled : 0;
  render();
  document.body.dataset.ready = "1";
}

// --- timeline: one row of cells per video ---

function buildTimeline() {
  const timeline = $("timeline");
  timeline.textContent = "";
  state.cells = [];
  state.videoStart = {};
  state.videoRows = {};
  let row = null;
  let cells = null;
  state.frames.forEach((frame, i) => {
    if (!(frame.video in state.videoStart)) {
      state.videoStart[frame.video] = i;
      row = document.createElement("div");
      row.className = "video-row";
      row.dataset.video = frame.video;
      const name = document.createElement("span");
      name.className = "video-name";
      name.textContent = frame.video;
      name.title = frame.video;
      cells = document.createElement("div");
      cells.className = "cells";
      row.append(name, cells);
      timeline.append(row);
      state.videoRows[frame.video] = row;
    }
    const cell = document.createElement("span");
    cell.className = `cell ${labelClass(frame.label)}`;
    cell.dataset.i = i;
    cell.title = `${frame.key}: ${LABEL_NAMES[frame.label]}`;
    cells.append(cell);
    state.cells.push(cell);
  });
  timeline.addEventListener("click", (event) => {
    const cell = event.target.closest(".cell");
    if (!cell) return;
    const i = Number(cell.dataset.i);
    if (event.shiftKey) {
      if (state.anchor === null) state.anchor = state.current;
    } else {
      state.anchor = null;
    }
    go(i);
  });
}

function paintCell(i) {
  const frame = state.frames[i];
  const cell = state.cells[i];
  cell.classList.remove("label-0", "label-1", "label-u");
  cell.classList.add(labelClass(frame.label));
  cell.title = `${frame.key}: ${LABEL_NAMES[frame.label]}`;
}

function selection() {
  const a = state.anchor === null ? state.current : state.anchor;
  return [Math.min(a, state.current), Math.max(a, state.current)];
}

function markTimeline() {
  for (const i of state.marked) state.cells[i].classList.remove("current", "selected");
  state.marked.clear();
  const [lo, hi] = selection();
  if (state.anchor !== null) {
    for (let i = lo; i <= hi; i++) {
      state.cells[i].classList.add("selected");
      state.marked.add(i);
    }
  }
  state.cells[state.current].classList.add("current");
  state.marked.add(state.current);
  for (const row of Object.values(state.videoRows)) row.classList.remove("current");
  state.videoRows[state.frames[state.current].video].classList.add("current");
}

// --- the current frame ---

function render() {
  if (!state.frames.length) {
    $("frame-info").textContent = "no frames";
    return;
  }
  const frame = state.frames[state.current];
  const start = state.videoStart[frame.video];
  const count = state.frames.filter((f) => f.video === frame.video).length;
  const info = $("frame-info");
  info.dataset.key = frame.key;
  info.textContent = `${frame.video} · frame ${frame.frame} · ${state.current - start + 1} / ${count} in this video`;
  document.body.dataset.current = frame.key;
  const badge = $("label-badge");
  badge.dataset.label = frame.label === null ? "u" : String(frame.label);
  badge.textContent = LABEL_NAMES[frame.label];
  const [lo, hi] = selection();
  $("selection-info").textContent =
    state.anchor === null ? "" : `${hi - lo + 1} frames selected (${state.frames[lo].key} … ${state.frames[hi].key})`;
  markTimeline();
  renderProgress();
  renderFilmstrip();
  drawFrame(frame);
}

function renderProgress() {
  let yes = 0;
  let no = 0;
  for (const f of state.frames) {
    if (f.label === 1) yes++;
    else if (f.label === 0) no++;
  }
  const total = state.frames.length;
  const done = yes + no;
  const pct = total ? Math.floor((100 * done) / total) : 0;
  const progress = $("progress");
  progress.dataset.labelled = done;
  progress.dataset.total = total;
  progress.textContent = `${done} / ${total} labelled (${pct} %) · ${yes} handover · ${no} not · ${total - done} to go`;
}

function renderFilmstrip() {
  const strip = $("filmstrip");
  strip.textContent = "";
  const video = state.frames[state.current].video;
  for (let i = state.current - FILMSTRIP_RADIUS; i <= state.current + FILMSTRIP_RADIUS; i++) {
    const frame = state.frames[i];
    if (!frame || frame.video !== video) continue;
    const figure = document.createElement("figure");
    figure.className = labelClass(frame.label) + (i === state.current ? " current" : "");
    figure.dataset.i = i;
    if (frame.image) {
      const img = document.createElement("img");
      img.loading = "lazy";
      img.alt = frame.key;
      img.src = frame.image;
      figure.append(img);
    }
    const caption = document.createElement("figcaption");
    caption.textContent = frame.frame;
    figure.append(caption);
    figure.addEventListener("click", () => {
      state.anchor = null;
      go(i);
    });
    strip.append(figure);
  }
}

function imageFor(url) {
  if (!state.images.has(url)) {
    const img = new Image();
    img.src = url;
    state.images.set(url, img);
    if (state.images.size > 32) state.images.delete(state.images.keys().next().value);
  }
  return state.images.get(url);
}

async function detailFor(key) {
  if (!state.hasDetections) return null;
  if (!state.details.has(key)) {
    state.details.set(key, await api(`/api/frame?key=${encodeURIComponent(key)}`));
    if (state.details.size > 200) state.details.delete(state.details.keys().next().value);
  }
  return state.details.get(key);
}

async function drawFrame(frame) {
  const canvas = $("frame-canvas");
  const key = frame.key;
  let detail = null;
  try {
    detail = await detailFor(key);
  } catch (err) {
    showStatus("error", `detections of ${key}: ${err.message}`);
  }
  const img = frame.image ? imageFor(frame.image) : null;
  if (img && !img.complete) {
    await new Promise((done) => {
      img.addEventListener("load", done, { once: true });
      img.addEventListener("error", done, { once: true });
    });
  }
  if (state.frames[state.current].key !== key) return; // moved on meanwhile
  const hasImage = img && img.naturalWidth > 0;
  const width = (detail && detail.width) || (hasImage ? img.naturalWidth : 640);
  const height = (detail && detail.height) || (hasImage ? img.naturalHeight : 480);
  // Drawn at screen resolution, in the image's pixel coordinates (detections are in original pixels).
  const scale = Math.min((window.innerWidth - 32) / width, (window.innerHeight * 0.62) / height);
  const dpr = window.devicePixelRatio || 1;
  canvas.width = Math.round(width * scale * dpr);
  canvas.height = Math.round(height * scale * dpr);
  canvas.style.width = `${Math.round(width * scale)}px`;
  canvas.style.height = `${Math.round(height * scale)}px`;
  const ctx = canvas.getContext("2d");
  ctx.setTransform(scale * dpr, 0, 0, scale * dpr, 0, 0);
  ctx.fillStyle = "#222";
  ctx.fillRect(0, 0, width, height);
  if (hasImage) {
    ctx.drawImage(img, 0, 0, width, height);
  } else {
    ctx.fillStyle = "#bbb";
    ctx.font = `${16 / scale}px sans-serif`;
    ctx.fillText(frame.image ? `cannot load ${frame.image}` : "no image file for this frame", 16 / scale, height / 2);
  }
  const counts = detail ? drawDetections(ctx, detail, 1 / scale) : { objects: 0, people: 0, faces: 0 };
  canvas.dataset.drawn = key;
  canvas.dataset.objects = counts.objects;
  canvas.dataset.people = counts.people;
  canvas.dataset.faces = counts.faces;
  preload();
}

window.addEventListener("resize", () => state.frames.length && drawFrame(state.frames[state.current]));

function strokeBox(ctx, box, color, width, dashed) {
  ctx.save();
  ctx.strokeStyle = color;
  ctx.lineWidth = width;
  if (dashed) ctx.setLineDash([width * 3, width * 2]);
  ctx.strokeRect(box[0], box[1], box[2] - box[0], box[3] - box[1]);
  ctx.restore();
}

function drawDetections(ctx, detail, pixel) {
  // `pixel`: one screen pixel in image units, so lines and text keep their size however the frame is scaled.
  const line = 2.5 * pixel;
  ctx.font = `${14 * pixel}px sans-serif`;
  for (const person of detail.people) {
    const color = person.selected ? "#36c5f0" : "#9aa5b1";
    strokeBox(ctx, person.box, color, line / 2, !person.selected);
    ctx.strokeStyle = color;
    ctx.lineWidth = person.selected ? line : line / 2;
    for (const [a, b] of state.skeleton) {
      const p = person.keypoints[a];
      const q = person.keypoints[b];
      ctx.beginPath();
      ctx.moveTo(p[0], p[1]);
      ctx.lineTo(q[0], q[1]);
      ctx.stroke();
    }
    person.keypoints.forEach((point, i) => {
      ctx.fillStyle = i <= 10 ? "#ffd23f" : color; // indices 0-10 feed the classifier
      ctx.beginPath();
      ctx.arc(point[0], point[1], line * 1.5, 0, 2 * Math.PI);
      ctx.fill();
    });
  }
  for (const object of detail.objects) {
    strokeBox(ctx, object.box, object.selected ? "#ffb000" : "#ff7a00", object.selected ? line * 1.5 : line / 2, !object.selected);
    if (object.selected) {
      ctx.fillStyle = "#ffb000";
      ctx.fillText(`${object.label} ${object.score.toFixed(2)}`, object.box[0], Math.max(14 * pixel, object.box[1] - 4 * pixel));
    }
  }
  for (const face of detail.faces) {
    strokeBox(ctx, face.box, face.selected ? "#e040fb" : "#b39ddb", face.selected ? line : line / 2, !face.selected);
    if (face.selected) drawHeadDirection(ctx, face, line);
  }
  return { objects: detail.objects.length, people: detail.people.length, faces: detail.faces.length };
}

function drawHeadDirection(ctx, face, line) {
  // Hopenet's convention: the face's forward axis projected onto the image.
  const [x1, y1, x2, y2] = face.box;
  const cx = (x1 + x2) / 2;
  const cy = (y1 + y2) / 2;
  const size = (x2 - x1) * 0.8;
  const yaw = (-face.yaw * Math.PI) / 180;
  const pitch = (face.pitch * Math.PI) / 180;
  ctx.save();
  ctx.strokeStyle = "#e040fb";
  ctx.lineWidth = line;
  ctx.beginPath();
  ctx.moveTo(cx, cy);
  ctx.lineTo(cx + size * Math.sin(yaw), cy - size * Math.cos(yaw) * Math.sin(pitch));
  ctx.stroke();
  ctx.restore();
}

function preload() {
  for (const i of [state.current + 1, state.current + 2, state.current - 1]) {
    const frame = state.frames[i];
    if (frame && frame.image) imageFor(frame.image);
  }
}

// --- moving and labelling ---

function go(i) {
  state.current = Math.max(0, Math.min(state.frames.length - 1, i));
  render();
}

function nextUnlabelled() {
  const n = state.frames.length;
  for (let step = 1; step <= n; step++) {
    const i = (state.current + step) % n;
    if (state.frames[i].label === null) return i;
  }
  return state.current;
}

function otherVideo(direction) {
  const videos = Object.keys(state.videoStart);
  const at = videos.indexOf(state.frames[state.current].video);
  const next = videos[Math.max(0, Math.min(videos.length - 1, at + direction))];
  return state.videoStart[next];
}

function showStatus(kind, text) {
  const status = $("save-status");
  status.dataset.state = kind;
  status.textContent = text;
}

function label(value) {
  const [lo, hi] = selection();
  const single = state.anchor === null;
  const indices = [];
  for (let i = lo; i <= hi; i++) indices.push(i);
  for (const i of indices) {
    state.frames[i].label = value;
    paintCell(i);
  }
  state.anchor = null;
  save(indices.map((i) => state.frames[i].key), value);
  if (single && state.current < state.frames.length - 1) state.current += 1; // label and move on
  render();
}

function save(keys, value) {
  for (const key of keys) state.unsent.set(key, value);
  flush();
}

// One save in flight at a time; changes made meanwhile are sent together when it returns (latest label per
// frame), so fast typing costs one store write per round trip, not one per key.
async function flush() {
  if (state.inFlight || state.unsent.size === 0) return;
  state.inFlight = true;
  const batch = new Map(state.unsent);
  state.unsent.clear();
  const byLabel = new Map();
  for (const [key, value] of batch) {
    if (!byLabel.has(value)) byLabel.set(value, []);
    byLabel.get(value).push(key);
  }
  showStatus("saving", `saving ${batch.size}…`);
  let failed = false;
  try {
    for (const [value, keys] of byLabel) {
      await api("/api/labels", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ keys, label: value }),
      });
    }
  } catch (err) {
    failed = true;
    state.unsent.clear();
    showStatus("error", `not saved: ${err.message} — showing the saved labels again`);
    await resync().catch(() => {});
  }
  state.inFlight = false;
  if (state.unsent.size) flush();
  else if (!failed) showStatus("idle", "saved");
}

async function resync() {
  const data = await api("/api/frames");
  const byKey = new Map(data.frames.map((f) => [f.key, f.label]));
  state.frames.forEach((frame, i) => {
    frame.label = byKey.has(frame.key) ? byKey.get(frame.key) : frame.label;
    paintCell(i);
  });
  render();
}

const KEY_LABELS = { 1: 1, 0: 0, u: null };

document.addEventListener("keydown", (event) => {
  if (!state.frames.length || event.ctrlKey || event.metaKey || event.altKey) return;
  const key = event.key.length === 1 ? event.key.toLowerCase() : event.key;
  if (key in KEY_LABELS) {
    label(KEY_LABELS[key]);
  } else if (key === "ArrowRight" || key === "ArrowLeft") {
    if (event.shiftKey) {
      if (state.anchor === null) state.anchor = state.current;
    } else {
      state.anchor = null;
    }
    go(state.current + (key === "ArrowRight" ? 1 : -1));
  } else if (key === "ArrowDown" || key === "ArrowUp") {
    state.anchor = null;
    go(otherVideo(key === "ArrowDown" ? 1 : -1));
  } else if (key === "Home" || key === "End") {
    state.anchor = null;
    const video = state.frames[state.current].video;
    const start = state.videoStart[video];
    const count = state.frames.filter((f) => f.video === video).length;
    go(key === "Home" ? start : start + count - 1);
  } else if (key === "n") {
    state.anchor = null;
    go(nextUnlabelled());
  } else if (key === "Escape") {
    state.anchor = null;
    render();
  } else {
    return;
  }
  event.preventDefault();
});

window.addEventListener("beforeunload", (event) => {
  if (state.inFlight || state.unsent.size) event.preventDefault(); // a save is still on its way
});

load().catch((err) => showStatus("error", `cannot load the frames: ${err.message}`));
