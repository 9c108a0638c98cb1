// SPDX-License-Identifier: MIT
// three.js as an independent BVH reader: its BVHLoader parses a BVH file, its AnimationMixer
// plays the clip, and the bones' world positions at every frame are written as JSON
// {"names": [...], "frames": [[[x, y, z], ...], ...]} (End Site bones left out), the format
// tools/blender_fk.py writes.
//
//   node threejs_fk.mjs IN.bvh OUT.json          (three from ./node_modules: npm ci here)
import fs from 'node:fs';
import * as THREE from 'three';
import { BVHLoader } from 'three/examples/jsm/loaders/BVHLoader.js';

const [input, output] = process.argv.slice(2);
if (!input || !output) {
  console.error('usage: node threejs_fk.mjs IN.bvh OUT.json');
  process.exit(2);
}
const result = new BVHLoader().parse(fs.readFileSync(input, 'utf8'));
const bones = result.skeleton.bones.filter((b) => b.name !== 'ENDSITE');
const root = result.skeleton.bones[0];
const holder = new THREE.Group();
holder.add(root);
const mixer = new THREE.AnimationMixer(holder);
const action = mixer.clipAction(result.clip);
action.setLoop(THREE.LoopOnce, 1);  // the last frame is the last frame, not frame 0 again
action.clampWhenFinished = true;
action.play();
const times = result.clip.tracks.length ? result.clip.tracks[0].times : [0];
const frames = [];
const p = new THREE.Vector3();
for (const t of times) {
  mixer.setTime(t);
  holder.updateMatrixWorld(true);
  frames.push(bones.map((b) => b.getWorldPosition(p).toArray()));
}
fs.writeFileSync(output, JSON.stringify({ names: bones.map((b) => b.name), frames }));
