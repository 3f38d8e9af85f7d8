(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("pf-data").textContent);
  var THREE = MeshCat.THREE;
  var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
  // orbit about the aircraft: move the camera's pivot there (meshcat's camera frame is y-up, rotated about x)
  var CT = D.camera.target, CO = D.camera.offset;
  viewer.set_transform(["Cameras", "default"], [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, CT[0], CT[1], CT[2], 1]);
  viewer.set_property(["Cameras", "default", "rotated", "<object>"], "position", [CO[0], CO[2], -CO[1]]);
  function f32(s) {
    if (!s) return new Float32Array(0);
    var b = atob(s), u = new Uint8Array(b.length);
    for (var i = 0; i < b.length; i++) u[i] = b.charCodeAt(i);
    return new Float32Array(u.buffer);
  }
  var K = D.t.length, NN = D.n_nodes, tri = D.triangles, nT = tri.length / 3;
  var nodes = f32(D.nodes), pressure = f32(D.pressure), wake = f32(D.wake);
  var nR = NN ? pressure.length / K : 0;
  document.getElementById("pf-title").textContent = D.title;
  document.getElementById("pf-lo").textContent = (-D.p_max).toPrecision(3);
  document.getElementById("pf-hi").textContent = "+" + D.p_max.toPrecision(3);
  function colour(p, out, o) {
    var s = Math.max(-1, Math.min(1, p / D.p_max)), a, b, w;
    var c0 = [0.23, 0.30, 0.75], c1 = [0.87, 0.87, 0.87], c2 = [0.71, 0.02, 0.15];
    if (s < 0) { a = c0; b = c1; w = s + 1; } else { a = c1; b = c2; w = s; }
    for (var j = 0; j < 3; j++) out[o + j] = a[j] + w * (b[j] - a[j]);
  }
  // surfaces: two triangles per vortex ring, flat-coloured by the ring's pressure jump
  var surf = null, surfPos = null, surfCol = null;
  if (NN) {
    var g = new THREE.BufferGeometry();
    surfPos = new Float32Array(nT * 9); surfCol = new Float32Array(nT * 9);
    g.setAttribute("position", new THREE.BufferAttribute(surfPos, 3));
    g.setAttribute("color", new THREE.BufferAttribute(surfCol, 3));
    surf = new THREE.Mesh(g, new THREE.MeshLambertMaterial({vertexColors: true, side: THREE.DoubleSide}));
    viewer.set_object(["pinflex", "surfaces"], surf);
  }
  // wake: translucent quads between its node lines
  var WR = D.wake_shape[0], WN = D.wake_shape[1], ws = D.wake_segments, nWS = ws.length / 2;
  var wakeMesh = null, wakePos = null;
  if (NN && WR > 1 && nWS) {
    var gw = new THREE.BufferGeometry();
    wakePos = new Float32Array((WR - 1) * nWS * 18);
    gw.setAttribute("position", new THREE.BufferAttribute(wakePos, 3));
    wakeMesh = new THREE.Mesh(gw, new THREE.MeshBasicMaterial({color: 0x4060a0, transparent: true, opacity: 0.25,
                                                               side: THREE.DoubleSide, depthWrite: false}));
    viewer.set_object(["pinflex", "wake"], wakeMesh);
  }
  // beams: reference line and section-frame ticks
  var beams = D.beams.map(function (b) {
    var n = b.n, gl = new THREE.BufferGeometry(), pos = new Float32Array(n * 3);
    gl.setAttribute("position", new THREE.BufferAttribute(pos, 3));
    var line = new THREE.Line(gl, new THREE.LineBasicMaterial({color: 0x000000}));
    var gt = new THREE.BufferGeometry(), tpos = new Float32Array(n * 18), tcol = new Float32Array(n * 18);
    for (var i = 0; i < n; i++) for (var a = 0; a < 3; a++) for (var e = 0; e < 2; e++)
      tcol[(i * 6 + a * 2 + e) * 3 + a] = 1;
    gt.setAttribute("position", new THREE.BufferAttribute(tpos, 3));
    gt.setAttribute("color", new THREE.BufferAttribute(tcol, 3));
    var ticks = new THREE.LineSegments(gt, new THREE.LineBasicMaterial({vertexColors: true}));
    viewer.set_object(["pinflex", "beams", b.name, "line"], line);
    viewer.set_object(["pinflex", "beams", b.name, "frames"], ticks);
    return {n: n, nodes: f32(b.nodes), frames: f32(b.frames), line: line, pos: pos, ticks: ticks, tpos: tpos};
  });
  // rigid bodies and joint axes: shapes moved by their world transforms
  function placed(obj, path) {
    obj.matrixAutoUpdate = false;
    viewer.set_object(path, obj);
    return obj;
  }
  var bodyPoses = f32(D.body_poses), bodies = D.bodies.map(function (b, i) {
    var s = b.size, geo = b.kind === "box" ? new THREE.BoxGeometry(s[0], s[1], s[2])
      : b.kind === "sphere" ? new THREE.SphereGeometry(s[0], 24, 16)
      : new THREE.CylinderGeometry(s[0], s[0], b.kind === "capsule" ? s[1] + 2 * s[0] : s[1], 24);
    var col = new THREE.Color(b.color[0], b.color[1], b.color[2]);
    var m = new THREE.MeshLambertMaterial({color: col, transparent: b.color[3] < 1, opacity: b.color[3]});
    return placed(new THREE.Mesh(geo, m), ["pinflex", "bodies", i + "_" + b.name]);
  });
  var jointPoses = f32(D.joint_poses), joints = D.joints.map(function (n) {
    return placed(new THREE.Mesh(new THREE.CylinderGeometry(0.006, 0.006, 0.2, 12),
                                 new THREE.MeshLambertMaterial({color: 0x202020})), ["pinflex", "joints", n]);
  });
  function setMatrix(obj, arr, o) {  // row-major 4x4 -> three.js
    obj.matrix.set(arr[o], arr[o + 1], arr[o + 2], arr[o + 3], arr[o + 4], arr[o + 5], arr[o + 6], arr[o + 7],
                   arr[o + 8], arr[o + 9], arr[o + 10], arr[o + 11], arr[o + 12], arr[o + 13], arr[o + 14], arr[o + 15]);
    obj.matrixWorldNeedsUpdate = true;
  }
  var current = 0;
  function show(k) {
    k = Math.max(0, Math.min(K - 1, k | 0));
    current = k;
    if (surf) {
      var o = k * NN * 3, po = k * nR;
      for (var t = 0; t < nT; t++) {
        var ring = (t / 2) | 0;
        for (var v = 0; v < 3; v++) {
          var n = tri[3 * t + v], d = (t * 3 + v) * 3;
          surfPos[d] = nodes[o + 3 * n]; surfPos[d + 1] = nodes[o + 3 * n + 1]; surfPos[d + 2] = nodes[o + 3 * n + 2];
          colour(pressure[po + ring], surfCol, d);
        }
      }
      surf.geometry.attributes.position.needsUpdate = true;
      surf.geometry.attributes.color.needsUpdate = true;
      surf.geometry.computeVertexNormals();
      surf.geometry.computeBoundingSphere();
    }
    if (wakeMesh) {
      var wo = k * WR * WN * 3, q = 0, order = [0, 1, 2, 0, 2, 3];
      for (var r = 0; r < WR - 1; r++) for (var s = 0; s < nWS; s++) {
        var a = ws[2 * s], b = ws[2 * s + 1];
        var c = [r * WN + a, r * WN + b, (r + 1) * WN + b, (r + 1) * WN + a];
        for (var j = 0; j < 6; j++) {
          var m = wo + 3 * c[order[j]];
          wakePos[q++] = wake[m]; wakePos[q++] = wake[m + 1]; wakePos[q++] = wake[m + 2];
        }
      }
      wakeMesh.geometry.attributes.position.needsUpdate = true;
      wakeMesh.geometry.computeBoundingSphere();
    }
    beams.forEach(function (b) {
      var o = k * b.n * 3, fo = k * b.n * 9;
      for (var i = 0; i < b.n; i++) {
        for (var j = 0; j < 3; j++) b.pos[3 * i + j] = b.nodes[o + 3 * i + j];
        for (var a = 0; a < 3; a++) for (var j2 = 0; j2 < 3; j2++) {
          var p = b.nodes[o + 3 * i + j2], d = b.frames[fo + 9 * i + 3 * j2 + a] * 0.04;
          b.tpos[(i * 6 + a * 2) * 3 + j2] = p; b.tpos[(i * 6 + a * 2 + 1) * 3 + j2] = p + d;
        }
      }
      b.line.geometry.attributes.position.needsUpdate = true;
      b.line.geometry.computeBoundingSphere();
      b.ticks.geometry.attributes.position.needsUpdate = true;
      b.ticks.geometry.computeBoundingSphere();
    });
    bodies.forEach(function (obj, i) { setMatrix(obj, bodyPoses, (k * bodies.length + i) * 16); });
    joints.forEach(function (obj, i) { setMatrix(obj, jointPoses, (k * joints.length + i) * 16); });
    slider.value = k;
    document.getElementById("pf-time").textContent = "t = " + D.t[k].toFixed(3) + " s";
    viewer.set_dirty();
  }
  var slider = document.getElementById("pf-slider"), button = document.getElementById("pf-play");
  slider.max = K - 1;
  var playing = true, t0 = null, start = 0;
  function frameAt(t) {
    var lo = 0, hi = K - 1;
    while (lo < hi) { var mid = (lo + hi + 1) >> 1; if (D.t[mid] <= t + 1e-12) lo = mid; else hi = mid - 1; }
    return lo;
  }
  function setPlaying(on) { playing = on; t0 = null; start = current; button.textContent = on ? "pause" : "play"; }
  button.onclick = function () { setPlaying(!playing); };
  slider.oninput = function () { setPlaying(false); show(+slider.value); };
  function tick(now) {
    if (playing && K > 1) {
      if (t0 === null) t0 = now;
      var span = D.t[K - 1] - D.t[0], t = D.t[start] + (now - t0) / 1000;
      if (t > D.t[K - 1]) { t0 = now; start = 0; t = D.t[0]; }
      show(frameAt(t));
    }
    requestAnimationFrame(tick);
  }
  var m = /[#&]t=([0-9.eE+-]+)/.exec(location.hash);
  window.pinflex = {
    frames: K, times: D.t,
    seek: function (t) { setPlaying(false); show(frameAt(t)); return D.t[current]; },
    play: function () { setPlaying(true); },
    frame: function () { return current; },
    setVisible: function (on) { viewer.set_property(["pinflex"], "visible", !!on); viewer.set_dirty(); },
    ready: true
  };
  show(0);
  if (m) window.pinflex.seek(parseFloat(m[1]));
  requestAnimationFrame(tick);
})();
