// SPDX-License-Identifier: MIT
#pragma once
// A motion viewer as one self-contained HTML file: no network, no library, our own JavaScript
// on a 2D canvas (perspective projection, floor grid). Clips side by side or overlaid in the
// canonical frame (Y up, extent 1, on the floor, facing +Z), play / pause, scrub, speed, orbit
// (drag), zoom (wheel), joints coloured by part slot, a joint's name under the pointer.
// The page reports itself in document.title ("samor view: N clips" once drawn, "samor view
// error: ..." when its script fails), which is what the browser test reads; `#t=SECONDS`
// opens it paused at that time.
//
//   std::vector<samor::io::ViewClip> clips = {...};          // canonical positions per frame
//   samor::io::write_view_page("walk.html", clips);

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/io/atomic_file.hpp>

namespace samor::io {

/// One clip on the page.
struct ViewClip {
  std::string name;                              // shown above it
  Tensor<double, dynamic_shape<3>> positions;    // (T, J, 3) canonical frame (Y up, extent about 1)
  std::vector<int> parents;                      // J, -1 for a root
  std::vector<std::string> joint_names;          // J
  std::vector<int> slots;                        // J part slots 0..7 (root, spine, head, tail, front l/r, hind l/r)
  double fps = 30;
};

struct ViewOptions {
  std::string title = "samor view";
  bool overlay = false;  // all clips at one place (default: side by side along X)
};

namespace detail {

// The page's script: everything it draws comes from the JSON in #samor-data.
inline constexpr const char* view_page_script = R"JS(
(function () {
  'use strict';
  var slotColours = ['#444444', '#7f5fbf', '#d4a017', '#8c564b', '#1f77b4', '#d62728', '#2ca02c', '#ff7f0e'];
  var slotNames = ['root', 'spine', 'head', 'tail', 'front_left', 'front_right', 'hind_left', 'hind_right'];
  function fail(e) { document.title = 'samor view error: ' + (e && e.message ? e.message : e); throw e; }
  window.addEventListener('error', function (ev) { document.title = 'samor view error: ' + ev.message; });
  try {
    var data = JSON.parse(document.getElementById('samor-data').textContent);
    var clips = data.clips;
    if (!clips || !clips.length) fail(new Error('no clips'));
    var canvas = document.getElementById('view'), ctx = canvas.getContext('2d');
    var play = document.getElementById('play'), scrub = document.getElementById('scrub');
    var speed = document.getElementById('speed'), layout = document.getElementById('layout');
    var clock = document.getElementById('clock'), hover = document.getElementById('hover');
    var duration = 0;
    clips.forEach(function (c) {
      if (c.positions.length !== c.frames * c.joints * 3) fail(new Error(c.name + ': positions do not match frames x joints'));
      duration = Math.max(duration, (c.frames - 1) / c.fps);
    });
    var state = { t: 0, playing: true, yaw: 0.6, pitch: 0.35, distance: 0, overlay: !!data.overlay, last: null };
    var m = /[#&]t=([0-9.]+)/.exec(location.hash);
    if (m) { state.t = Math.min(duration, parseFloat(m[1])); state.playing = false; }
    layout.value = state.overlay ? 'overlay' : 'side';
    function offsetOf(i) { return state.overlay ? 0 : (i - (clips.length - 1) / 2) * 1.6; }
    state.distance = 2.4 + (state.overlay ? 0 : clips.length * 0.9);
    function resize() {
      var w = Math.max(320, window.innerWidth - 16), h = Math.max(240, window.innerHeight - 90);
      canvas.width = w; canvas.height = h;
    }
    function project(p) {  // world (x, y, z) -> screen (x, y, depth); camera orbits (0, 0.5, 0)
      var cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
      var x = p[0], y = p[1] - 0.5, z = p[2];
      var x1 = cy * x - sy * z, z1 = sy * x + cy * z;
      var y2 = cp * y - sp * z1, z2 = sp * y + cp * z1;
      var depth = state.distance - z2;
      var f = 0.9 * Math.min(canvas.width, canvas.height) / Math.max(depth, 0.05);
      return [canvas.width / 2 + f * x1, canvas.height * 0.55 - f * y2, depth];
    }
    function framePositions(c, t) {
      var k = Math.min(c.frames - 1, Math.max(0, Math.round(t * c.fps))), J = c.joints, out = [];
      for (var j = 0; j < J; ++j) {
        var b = (k * J + j) * 3;
        out.push([c.positions[b], c.positions[b + 1], c.positions[b + 2]]);
      }
      return out;
    }
    var screen = [];  // per clip, per joint: projected point (for hover)
    function draw() {
      ctx.fillStyle = '#f7f7f2';
      ctx.fillRect(0, 0, canvas.width, canvas.height);
      ctx.strokeStyle = '#d8d8d0'; ctx.lineWidth = 1;  // floor grid
      for (var g = -4; g <= 4; ++g) {
        var a = project([g * 0.5, 0, -2]), b = project([g * 0.5, 0, 2]);
        ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
        a = project([-2, 0, g * 0.5]); b = project([2, 0, g * 0.5]);
        ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
      }
      screen = [];
      clips.forEach(function (c, i) {
        var pos = framePositions(c, state.t), dx = offsetOf(i), pts = [];
        for (var j = 0; j < c.joints; ++j) pts.push(project([pos[j][0] + dx, pos[j][1], pos[j][2]]));
        screen.push(pts);
        ctx.lineWidth = 2.5;
        for (j = 0; j < c.joints; ++j) {
          var p = c.parents[j];
          if (p < 0) continue;
          ctx.strokeStyle = slotColours[c.slots[j]] || '#000';
          ctx.beginPath(); ctx.moveTo(pts[p][0], pts[p][1]); ctx.lineTo(pts[j][0], pts[j][1]); ctx.stroke();
        }
        for (j = 0; j < c.joints; ++j) {
          ctx.fillStyle = slotColours[c.slots[j]] || '#000';
          ctx.beginPath(); ctx.arc(pts[j][0], pts[j][1], 3, 0, 2 * Math.PI); ctx.fill();
        }
        var top = project([dx, 1.15, 0]);
        ctx.fillStyle = '#222'; ctx.font = '13px sans-serif'; ctx.textAlign = 'center';
        ctx.fillText(c.name, top[0], Math.max(14, top[1]));
      });
      clock.textContent = state.t.toFixed(2) + ' / ' + duration.toFixed(2) + ' s';
      scrub.value = duration > 0 ? String(Math.round(1000 * state.t / duration)) : '0';
    }
    function tick(now) {
      if (state.playing) {
        if (state.last !== null) {
          state.t += (now - state.last) / 1000 * parseFloat(speed.value);
          if (state.t > duration) state.t = duration > 0 ? state.t % duration : 0;
        }
        state.last = now;
      } else {
        state.last = null;
      }
      draw();
      window.requestAnimationFrame(tick);
    }
    play.addEventListener('click', function () { state.playing = !state.playing; play.textContent = state.playing ? 'pause' : 'play'; });
    scrub.addEventListener('input', function () { state.playing = false; play.textContent = 'play'; state.t = duration * scrub.value / 1000; draw(); });
    layout.addEventListener('change', function () { state.overlay = layout.value === 'overlay'; draw(); });
    var drag = null;
    canvas.addEventListener('mousedown', function (e) { drag = [e.clientX, e.clientY]; });
    window.addEventListener('mouseup', function () { drag = null; });
    canvas.addEventListener('mousemove', function (e) {
      if (drag) {
        state.yaw += (e.clientX - drag[0]) * 0.01;
        state.pitch = Math.max(-1.4, Math.min(1.4, state.pitch + (e.clientY - drag[1]) * 0.01));
        drag = [e.clientX, e.clientY];
        draw();
        return;
      }
      var r = canvas.getBoundingClientRect(), x = e.clientX - r.left, y = e.clientY - r.top, best = null, bd = 64;
      screen.forEach(function (pts, i) {
        pts.forEach(function (p, j) {
          var d = (p[0] - x) * (p[0] - x) + (p[1] - y) * (p[1] - y);
          if (d < bd) { bd = d; best = [i, j]; }
        });
      });
      hover.textContent = best ? clips[best[0]].name + ': ' + clips[best[0]].names[best[1]] + ' (' + slotNames[clips[best[0]].slots[best[1]]] + ')' : '';
    });
    canvas.addEventListener('wheel', function (e) {
      e.preventDefault();
      state.distance = Math.max(0.8, Math.min(40, state.distance * Math.exp(e.deltaY * 0.001)));
      draw();
    }, { passive: false });
    window.addEventListener('resize', function () { resize(); draw(); });
    resize();
    play.textContent = state.playing ? 'pause' : 'play';
    draw();
    document.title = 'samor view: ' + clips.length + ' clip' + (clips.length === 1 ? '' : 's');
    window.requestAnimationFrame(tick);
  } catch (e) {
    fail(e);
  }
})();
)JS";

// JSON text that may sit inside a <script> element: no '<' at all ("</script>" or "<!--" in a
// joint name cannot end or change it); '<' only occurs inside JSON strings, where \u003c is it.
inline std::string script_safe(const std::string& s) {
  std::string out;
  out.reserve(s.size());
  for (char c : s) {
    if (c == '<') out += "\\u003c";
    else out += c;
  }
  return out;
}

inline std::string html_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '&') out += "&amp;";
    else if (c == '<') out += "&lt;";
    else if (c == '>') out += "&gt;";
    else if (c == '"') out += "&quot;";
    else out += c;
  }
  return out;
}

}  // namespace detail

/// The page's HTML. Throws samor::error for a clip whose arrays disagree or hold a non-finite
/// position.
inline std::string format_view_page(const std::vector<ViewClip>& clips, const ViewOptions& options = {}) {
  if (clips.empty()) throw error("samor::io::format_view_page: no clips");
  nlohmann::json data;
  data["overlay"] = options.overlay;
  data["clips"] = nlohmann::json::array();
  for (const auto& c : clips) {
    const auto e = c.positions.extents();
    const index_t T = e[0], J = e[1];
    if (T < 1 || J < 1 || e[2] != 3) throw shape_error("samor::io::format_view_page: " + c.name + ": positions must be (T, J, 3) with T, J >= 1");
    if (static_cast<index_t>(c.parents.size()) != J || static_cast<index_t>(c.joint_names.size()) != J ||
        static_cast<index_t>(c.slots.size()) != J)
      throw shape_error("samor::io::format_view_page: " + c.name + ": parents, names and slots must have one entry per joint");
    if (!(c.fps > 0) || !std::isfinite(c.fps)) throw error("samor::io::format_view_page: " + c.name + ": fps must be > 0");
    std::vector<double> flat(static_cast<std::size_t>(T * J * 3));
    for (std::size_t i = 0; i < flat.size(); ++i) {
      const double v = c.positions.data()[i];
      if (!std::isfinite(v)) throw error("samor::io::format_view_page: " + c.name + ": a position is not finite");
      flat[i] = std::round(v * 1e4) / 1e4;  // 0.1 mm of a 1 m character: the page stays small
    }
    for (int s : c.slots)
      if (s < 0 || s > 7) throw error("samor::io::format_view_page: " + c.name + ": part slot out of 0..7");
    data["clips"].push_back({{"name", c.name},
                             {"fps", c.fps},
                             {"frames", T},
                             {"joints", J},
                             {"parents", c.parents},
                             {"names", c.joint_names},
                             {"slots", c.slots},
                             {"positions", flat}});
  }
  const std::string json = data.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  std::string html;
  html += "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>" + detail::html_escape(options.title) + "</title>\n";
  html += "<style>body{margin:8px;font:13px sans-serif;background:#fff;color:#222}#bar{display:flex;gap:10px;align-items:center;"
          "margin-bottom:6px}#scrub{flex:1}canvas{display:block;border:1px solid #ccc;cursor:grab}#hover{min-height:1.2em;color:#555}"
          "</style>\n</head>\n<body>\n";
  html += "<div id=\"bar\"><button id=\"play\">pause</button><input id=\"scrub\" type=\"range\" min=\"0\" max=\"1000\" value=\"0\">"
          "<span id=\"clock\"></span><label>speed <select id=\"speed\"><option value=\"0.25\">0.25x</option><option value=\"0.5\">0.5x"
          "</option><option value=\"1\" selected>1x</option><option value=\"2\">2x</option></select></label><select id=\"layout\">"
          "<option value=\"side\">side by side</option><option value=\"overlay\">overlaid</option></select></div>\n";
  html += "<canvas id=\"view\" width=\"960\" height=\"540\"></canvas>\n<div id=\"hover\"></div>\n";
  html += "<script type=\"application/json\" id=\"samor-data\">" + detail::script_safe(json) + "</script>\n";
  html += "<script>" + std::string(detail::view_page_script) + "</script>\n</body>\n</html>\n";
  return html;
}

/// Writes the page atomically.
inline void write_view_page(const std::filesystem::path& path, const std::vector<ViewClip>& clips, const ViewOptions& options = {}) {
  io::write_file_atomically(path, format_view_page(clips, options));
}

}  // namespace samor::io
