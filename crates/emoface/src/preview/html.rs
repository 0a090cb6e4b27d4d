//! A self-contained HTML player: the drawn face and the control curves, in sync with the speech.
//!
//! One file with everything inside (the speech as a base64 WAV, the face program and its per-frame
//! variables, the curves as JSON, the drawing code) and nothing fetched from the network. It plays
//! with the Play button or the space bar, seeks with the slider, and shows the frame number. While it
//! plays the speech's clock drives the frames; without speech (or when the browser will not play it)
//! the wall clock does.
//!
//! The page keeps its state in `<body>` attributes, for tests and scripts: `data-state` (`ready`,
//! `playing`, `paused`, `ended`), `data-frame` (shown frame), `data-frames-shown` (frames drawn while
//! playing) and `data-clock` (`audio`, `wall`, or `pending` while the speech is starting). Opening it
//! with `#autoplay` starts playback on load.

use base64::Engine as _;
use serde::Serialize;

use super::curves::{PANELS, envelope, panel_range};
use super::face::{self, DESIGN_HEIGHT, DESIGN_WIDTH, Program};
use super::wav_bytes;
use crate::animation::Animation;
use crate::audio::Speech;
use crate::rig::Rig;

#[derive(Serialize)]
struct Series {
    label: &'static str,
    colour: (u8, u8, u8),
    values: Vec<f32>,
}

#[derive(Serialize)]
struct PanelData {
    title: &'static str,
    range: (f32, f32),
    series: Vec<Series>,
}

#[derive(Serialize)]
struct PlayerData {
    fps: u32,
    frames: usize,
    duration: f64,
    width: f32,
    height: f32,
    program: Program,
    /// Variables of frame 0.
    base: Vec<f32>,
    /// Indices of the variables that change over the clip...
    moving: Vec<usize>,
    /// ...and their values, one row per frame.
    rows: Vec<Vec<f32>>,
    panels: Vec<PanelData>,
    /// Waveform envelope (min, max) per column, or empty without speech.
    wave: Vec<(f32, f32)>,
}

/// One decimal of a design unit (a quarter pixel at 400 px wide) is plenty, and keeps the file small.
fn coarse(v: f32) -> f32 {
    (v * 10.0).round() / 10.0
}

fn three_decimals(v: f32) -> f32 {
    (v * 1000.0).round() / 1000.0
}

fn player_data(anim: &Animation, speech: Option<&Speech>) -> PlayerData {
    let rig = Rig::metahuman();
    let vars: Vec<Vec<f32>> = anim
        .frames()
        .iter()
        .map(|f| face::face_frame(f).into_iter().map(coarse).collect())
        .collect();
    let base = vars[0].clone();
    let moving: Vec<usize> = (0..base.len())
        .filter(|&i| vars.iter().any(|v| v[i] != base[i]))
        .collect();
    let rows = vars
        .iter()
        .map(|v| moving.iter().map(|&i| v[i]).collect())
        .collect();
    let panels = PANELS
        .iter()
        .map(|p| PanelData {
            title: p.title,
            range: panel_range(anim, p),
            series: p
                .curves
                .iter()
                .map(|&(label, control, colour)| Series {
                    label,
                    colour,
                    values: anim
                        .channel(rig.column(control))
                        .into_iter()
                        .map(three_decimals)
                        .collect(),
                })
                .collect(),
        })
        .collect();
    let wave = speech
        .map(|s| {
            envelope(s, anim.duration_s(), 900)
                .into_iter()
                .map(|(lo, hi)| (three_decimals(lo), three_decimals(hi)))
                .collect()
        })
        .unwrap_or_default();
    PlayerData {
        fps: anim.fps(),
        frames: anim.len(),
        duration: anim.duration_s(),
        width: DESIGN_WIDTH,
        height: DESIGN_HEIGHT,
        program: face::program(),
        base,
        moving,
        rows,
        panels,
        wave,
    }
}

/// The player page of an animation with at least one frame.
pub fn html_string(anim: &Animation, speech: Option<&Speech>) -> String {
    // Plain numbers and names always serialise; `</` cannot occur in them, so the JSON is safe inside
    // a <script> element.
    let data = serde_json::to_string(&player_data(anim, speech)).unwrap_or_default();
    let audio = match speech {
        Some(s) => format!(
            "<audio id=\"audio\" preload=\"auto\" src=\"data:audio/wav;base64,{}\"></audio>",
            base64::engine::general_purpose::STANDARD.encode(wav_bytes(s))
        ),
        None => String::new(),
    };
    TEMPLATE
        .replace("{{FRAMES}}", &anim.len().to_string())
        .replace("{{LAST}}", &anim.len().saturating_sub(1).to_string())
        .replace("{{AUDIO}}", &audio)
        .replace("{{DATA}}", &data)
}

const TEMPLATE: &str = r##"<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>emoface preview</title>
<style>
  body { margin: 0; font: 15px system-ui, sans-serif; background: #f4f5f8; color: #223; }
  header { display: flex; gap: 14px; align-items: center; padding: 12px 16px; }
  header h1 { font-size: 17px; margin: 0 12px 0 0; font-weight: 600; }
  button { font: inherit; padding: 6px 18px; border-radius: 6px; border: 1px solid #99a; background: #fff; cursor: pointer; }
  #seek { flex: 1; max-width: 640px; }
  #counter { font-variant-numeric: tabular-nums; min-width: 210px; }
  main { display: flex; gap: 16px; padding: 0 16px 16px; flex-wrap: wrap; align-items: flex-start; }
  canvas { background: #fff; border-radius: 8px; box-shadow: 0 1px 3px rgba(0,0,0,.15); }
</style>
</head>
<body data-state="loading" data-frame="0" data-frames-shown="0" data-clock="none">
<header>
  <h1>emoface</h1>
  <button id="play" type="button">Play</button>
  <input id="seek" type="range" min="0" max="{{LAST}}" value="0" aria-label="frame">
  <span id="counter">frame 1 / {{FRAMES}}</span>
</header>
<main>
  <canvas id="face" width="400" height="480"></canvas>
  <canvas id="curves" width="760" height="480"></canvas>
</main>
{{AUDIO}}
<script type="application/json" id="emoface-data">{{DATA}}</script>
<script>
"use strict";
(function () {
  const data = JSON.parse(document.getElementById("emoface-data").textContent);
  const body = document.body;
  const audio = document.getElementById("audio");
  const playButton = document.getElementById("play");
  const seek = document.getElementById("seek");
  const counter = document.getElementById("counter");
  const faceCanvas = document.getElementById("face");
  const face = faceCanvas.getContext("2d");
  const curveCanvas = document.getElementById("curves");
  const curves = curveCanvas.getContext("2d");
  const vars = data.base.slice();

  // --- the face: the program from emoface's preview::face, drawn with its variables ---
  function frameVars(i) {
    const row = data.rows[i];
    for (let k = 0; k < data.moving.length; k++) vars[data.moving[k]] = row[k];
  }
  function buildPath(segs) {
    const p = new Path2D();
    for (const s of segs) {
      if (s === "Z") { p.closePath(); continue; }
      const op = Object.keys(s)[0];
      const a = s[op].map(function (i) { return vars[i]; });
      if (op === "M") p.moveTo(a[0], a[1]);
      else if (op === "L") p.lineTo(a[0], a[1]);
      else if (op === "Q") p.quadraticCurveTo(a[0], a[1], a[2], a[3]);
      else if (op === "C") p.bezierCurveTo(a[0], a[1], a[2], a[3], a[4], a[5]);
      else if (op === "E") {
        if (a[2] > 0 && a[3] > 0) { p.moveTo(a[0] + a[2], a[1]); p.ellipse(a[0], a[1], a[2], a[3], 0, 0, 2 * Math.PI); }
      }
    }
    return p;
  }
  function css(c, alpha) {
    return "rgba(" + c[0] + "," + c[1] + "," + c[2] + "," + (c[3] / 255 * alpha) + ")";
  }
  function drawFace(i) {
    frameVars(i);
    const scale = faceCanvas.width / data.width;
    face.setTransform(1, 0, 0, 1, 0, 0);
    face.fillStyle = "rgb(236,240,245)";
    face.fillRect(0, 0, faceCanvas.width, faceCanvas.height);
    face.setTransform(scale, 0, 0, scale, 0, 0);
    face.lineCap = "round";
    face.lineJoin = "round";
    const paths = [];
    data.program.shapes.forEach(function (shape, k) {
      const path = buildPath(shape.path);
      paths[k] = path;
      const alpha = shape.alpha === null ? 1 : Math.max(0, Math.min(1, vars[shape.alpha]));
      face.save();
      if (shape.clip !== null) face.clip(paths[shape.clip]);
      if (shape.ink.Fill) { face.fillStyle = css(shape.ink.Fill, alpha); face.fill(path); }
      else { face.strokeStyle = css(shape.ink.Stroke[0], alpha); face.lineWidth = shape.ink.Stroke[1]; face.stroke(path); }
      face.restore();
    });
  }

  // --- the curves: drawn once, then a play head ---
  const plot = document.createElement("canvas");
  plot.width = curveCanvas.width;
  plot.height = curveCanvas.height;
  const left = 58, right = 8;
  const panels = (data.wave.length ? 1 : 0) + data.panels.length;
  const panelHeight = (plot.height - 24) / panels;
  function xOf(t) { return left + (plot.width - left - right) * t / data.duration; }
  (function drawCurves() {
    const g = plot.getContext("2d");
    g.fillStyle = "#fff";
    g.fillRect(0, 0, plot.width, plot.height);
    g.font = "12px system-ui, sans-serif";
    let top = 4;
    function frame(title, lo, hi) {
      g.strokeStyle = "#ddd";
      g.strokeRect(left, top, plot.width - left - right, panelHeight - 8);
      g.fillStyle = "#334";
      g.fillText(title, 6, top + 14);
      g.fillStyle = "#889";
      g.fillText(hi.toFixed(2), 6, top + 28);
      g.fillText(lo.toFixed(2), 6, top + panelHeight - 10);
    }
    if (data.wave.length) {
      frame("speech", -1, 1);
      let peak = 1e-6;
      data.wave.forEach(function (w) { peak = Math.max(peak, -w[0], w[1]); });
      const mid = top + (panelHeight - 8) / 2, half = (panelHeight - 12) / 2;
      g.strokeStyle = "rgb(90,100,120)";
      g.beginPath();
      data.wave.forEach(function (w, i) {
        const x = xOf(data.duration * i / data.wave.length);
        g.moveTo(x, mid - half * w[1] / peak);
        g.lineTo(x, mid - half * w[0] / peak + 0.5);
      });
      g.stroke();
      top += panelHeight;
    }
    data.panels.forEach(function (panel) {
      const lo = panel.range[0], hi = panel.range[1];
      frame(panel.title, lo, hi);
      const y = function (v) { return top + 2 + (panelHeight - 12) * (hi - v) / (hi - lo); };
      let lx = plot.width - right - 8;
      panel.series.slice().reverse().forEach(function (s) {
        const c = "rgb(" + s.colour.join(",") + ")";
        g.strokeStyle = c;
        g.lineWidth = 1.5;
        g.beginPath();
        s.values.forEach(function (v, t) {
          const x = xOf(t / data.fps);
          if (t === 0) g.moveTo(x, y(v)); else g.lineTo(x, y(v));
        });
        g.stroke();
        const w = g.measureText(s.label).width;
        lx -= w + 22;
        g.fillStyle = c;
        g.fillRect(lx, top + 6, 12, 3);
        g.fillText(s.label, lx + 15, top + 12);
      });
      top += panelHeight;
    });
    g.fillStyle = "#556";
    for (let s = 0; s <= data.duration; s += Math.max(0.5, Math.ceil(data.duration / 12))) {
      g.fillText(s.toFixed(1) + " s", xOf(s) - 10, plot.height - 6);
    }
  })();
  function drawCurvesAt(i) {
    curves.drawImage(plot, 0, 0);
    const x = xOf(i / data.fps);
    curves.strokeStyle = "rgba(200,30,30,0.9)";
    curves.lineWidth = 2;
    curves.beginPath();
    curves.moveTo(x, 2);
    curves.lineTo(x, plot.height - 22);
    curves.stroke();
  }

  // --- playback ---
  let shown = -1, framesShown = 0, playing = false, clock = "wall";
  let wallStart = 0, wallOffset = 0;
  function show(i, counting) {
    i = Math.max(0, Math.min(data.frames - 1, i));
    if (i === shown) return;
    shown = i;
    drawFace(i);
    drawCurvesAt(i);
    seek.value = i;
    counter.textContent = "frame " + (i + 1) + " / " + data.frames + "  (" + (i / data.fps).toFixed(2) + " s)";
    body.dataset.frame = i;
    if (counting) body.dataset.framesShown = ++framesShown;
  }
  function now() {
    if (clock === "audio") return audio.currentTime;
    // Until the speech has started, hold the frame: the face must not run ahead of the sound.
    if (clock === "pending") return wallOffset;
    return wallOffset + (performance.now() - wallStart) / 1000;
  }
  function setState(state) {
    body.dataset.state = state;
    body.dataset.clock = clock;
    playButton.textContent = state === "playing" ? "Pause" : "Play";
  }
  let rafId = 0, timerId = 0;
  function schedule() {
    rafId = requestAnimationFrame(tick);
    // A timer too, for views that get no animation frames (headless browsers, some embeds).
    timerId = setTimeout(tick, 1000 / data.fps);
  }
  function tick() {
    cancelAnimationFrame(rafId);
    clearTimeout(timerId);
    if (!playing) return;
    const t = now();
    if (t >= data.duration) {
      show(data.frames - 1, true);
      stop("ended");
      return;
    }
    show(Math.floor(t * data.fps), true);
    schedule();
  }
  function play() {
    if (playing) return;
    let from = shown >= data.frames - 1 ? 0 : Math.max(shown, 0) / data.fps;
    playing = true;
    wallOffset = from;
    wallStart = performance.now();
    clock = audio ? "pending" : "wall";
    setState("playing");
    if (audio) {
      audio.currentTime = from;
      Promise.resolve(audio.play()).then(function () {
        if (playing) { clock = "audio"; body.dataset.clock = clock; }
      }).catch(function () {
        // The browser will not play sound (autoplay rules, no device): run on the wall clock.
        if (playing) { clock = "wall"; wallStart = performance.now(); body.dataset.clock = clock; }
      });
    }
    schedule();
  }
  function stop(state) {
    if (playing && audio) audio.pause();
    playing = false;
    setState(state);
  }
  playButton.addEventListener("click", function () { if (playing) stop("paused"); else play(); });
  seek.addEventListener("input", function () {
    const i = parseInt(seek.value, 10);
    if (playing) stop("paused");
    show(i, false);
    if (audio) audio.currentTime = i / data.fps;
  });
  document.addEventListener("keydown", function (e) {
    if (e.code === "Space") { e.preventDefault(); playButton.click(); }
  });
  show(0, false);
  setState("ready");
  if (location.hash === "#autoplay") play();
})();
</script>
</body>
</html>
"##;
