"""Simulator cost: frames rendered per second and seconds per submap of the demo profile.

  rendering    frames/s of the renderer alone on one chunk of colon (demo resolution), with 1 thread
               and with the configured threads (ratio = parallel speed-up; images are identical);
  demo         one full `demo` simulation (seed 100: benchmarks use 100-199): wall and CPU seconds,
               seconds per submap, and where the time goes (anatomy, trajectory, texture, render,
               points, write);
  tiny         the same for the test profile.

    .venv/bin/python bench/simulate.py [--frames 40] [--skip-demo]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from colonslam.sim.appearance import Appearance
from colonslam.sim.geometry import FisheyeCamera, look_rotation, make_pose
from colonslam.sim.mesh import Deformation
from colonslam.sim.profiles import profile_config
from colonslam.sim.render import ChunkScene, Renderer
from colonslam.sim.sequences import simulate_profile
from colonslam.sim.simulate import procedural_world, stream
from colonslam.sim.texture import TextureAtlas

SEED = 100


def render_rate(frames: int, threads: int) -> tuple[float, float]:
    """Frames/s on a fixed chunk (1 thread, `threads` threads); the second number is wall-clock."""
    config = profile_config("demo")
    world = procedural_world(config, SEED)
    line = world.centreline
    atlas = TextureAtlas(line.length, config.appearance, stream(SEED, "texture"), world.landmarks)
    appearance = Appearance(line, config.appearance, stream(SEED, "fluids"))
    deformation = Deformation.random(stream(SEED, "deformation"), 1.6, 0.06)
    camera = FisheyeCamera.from_fov(config.render.width, config.render.height, config.render.fov_deg)
    renderer = Renderer(camera, config.render)
    s0 = 700.0
    atlas.ensure(s0 - 60, s0 + 320)
    scene = ChunkScene(world.surface.chunk(s0 - 45, s0 + 300, 0.0, deformation))
    poses = []
    for i in range(frames):
        s = s0 + 0.5 * i
        p = line.point(s)
        poses.append(make_pose(look_rotation(line.point(s + 35) - p, line.frame(s)[2]), p))
    job = lambda i: renderer.render(scene, poses[i], atlas, appearance.state(i / 25), stream(SEED, f"n{i}"))
    job(0)
    rates = []
    for n in (1, threads):
        start = time.perf_counter()
        if n == 1:
            for i in range(frames):
                job(i)
        else:
            with ThreadPoolExecutor(n) as pool:
                list(pool.map(job, range(frames)))
        rates.append(frames / (time.perf_counter() - start))
    return rates[0], rates[1]


def full_run(profile: str, workdir: Path) -> None:
    cpu = time.process_time()
    result = simulate_profile(workdir / profile, profile, seed=SEED)
    cpu = time.process_time() - cpu
    t = result.timings
    parts = ", ".join(f"{k} {t[k]:.1f}" for k in ("anatomy", "trajectory", "texture", "render", "points", "write")
                      if k in t)
    print(f"{profile:<5} {result.num_submaps} submaps, {result.num_keyframes} keyframes: {result.seconds:.1f} s wall "
          f"({cpu:.1f} s CPU in this process), {result.seconds / result.num_submaps:.2f} s per submap, "
          f"{result.num_keyframes / t['render']:.1f} frames/s in the loop")
    print(f"      where (s): {parts}")
    print(f"      labels: {result.statistics.format()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--skip-demo", action="store_true")
    args = parser.parse_args()
    threads = profile_config("demo").render.threads
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.1f}")
    one, many = render_rate(args.frames, threads)
    size = profile_config("demo").render
    print(f"render {size.width}x{size.height}: {one:.1f} frames/s (1 thread), {many:.1f} frames/s "
          f"({threads} threads), speed-up x{many / one:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        full_run("tiny", Path(tmp))
        if not args.skip_demo:
            full_run("demo", Path(tmp))


if __name__ == "__main__":
    main()
