#!/usr/bin/env python3
"""Benchmark of the video path: frames/s of ``render_video`` against bare
``Renderer.render`` of the same scene at the same size, in the same run; and the wall time of
``quadfl reproduce`` with and without video.

    python scripts/bench_video.py                   # 960x540, 240 frames, best of 2, plus reproduce
    python scripts/bench_video.py --size 1280x720 --no-reproduce
    python scripts/bench_video.py --scenario examples/xframe-mjcf.toml --no-reproduce   # an imported MJCF

"Bare" is what any MuJoCo video needs at least: pose the model (mj_kinematics), ``update_scene``
and one ``render`` per frame, same model, camera, size and shadow setting. The video path adds
the reference polyline, trail, thrust arrows, markers, the sky, the text overlay, the close-up inset
(a second view of the scene into a corner of the frame, on the frames where the main view shows the
vehicle small: about a third of Sim 1's chase frames), H.264 encoding and the file. Aim: ratio >= 0.8. Timings on a shared machine are noisy: each is the best of ``--repeat``,
bare and video interleaved. Profile (960x540, llvmpipe): mjr_readPixels, where llvmpipe finishes the
frame, is ~85 % of the time; the extras cost ~2 ms/frame of Python, the overlay ~1.5 ms; the rest
of the gap is x264 (veryfast) competing with llvmpipe for the 2 cores.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _wrong_gl_backend() -> bool:
    """True when mujoco was already imported without MUJOCO_GL=egl (e.g. by scripts/bench.py)."""
    if "mujoco" not in sys.modules:
        return False
    try:
        from mujoco.rendering.classic import gl_context

        return str(getattr(gl_context, "_MUJOCO_GL", "egl")) not in ("egl", "osmesa")
    except Exception:
        return False


def _bench_frames(
    size: tuple[int, int], n_frames: int, fps: float, camera: str, repeat: int, scenario: str = "sim1"
) -> None:
    import mujoco

    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.simulate import simulate
    from quadfl.viz.render import LogReplay, render_video

    duration = round(n_frames / fps + 0.001, 3)
    log = simulate(load_scenario(scenario).with_overrides(duration=duration), "mujoco")
    width, height = size
    with LogReplay([log], width, height, camera) as replay:
        times = replay.frame_times(fps)[:n_frames]
        lookat = replay.chase_lookat(times) if camera == "chase" else [None] * len(times)
        r = replay.renderer

        def bare() -> None:
            for t, la in zip(times, lookat):
                replay._pose(float(t))
                if la is not None:
                    replay.cam.lookat[:] = la
                r.update_scene(replay.data, camera=replay.cam, scene_option=replay.option)
                r.render()

        def scene_and_extras() -> None:
            for t, la in zip(times, lookat):
                replay.update_scene(float(t), la)
                r.render()

        def frames_only() -> None:
            for _ in replay.frames(fps):
                pass

        bare()  # warm-up: GL context, textures
        best = {"bare": float("inf"), "extras": float("inf"), "frames": float("inf"), "video": float("inf")}
        with tempfile.TemporaryDirectory() as tmp:
            for _ in range(repeat):
                for name, fn in (("bare", bare), ("extras", scene_and_extras), ("frames", frames_only)):
                    t0 = time.perf_counter()
                    fn()
                    best[name] = min(best[name], time.perf_counter() - t0)
                t0 = time.perf_counter()
                res = render_video(log, Path(tmp) / "bench.mp4", camera=camera, fps=fps, size=size)
                best["video"] = min(best["video"], time.perf_counter() - t0)
        n = len(times)
        assert res.frames == n, (res.frames, n)
    fps_of = {k: n / v for k, v in best.items()}
    print(
        f"== video: {n} frames of {scenario} at {width}x{height}, {camera} camera, shadows off, llvmpipe (MUJOCO_GL="
        f"{os.environ.get('MUJOCO_GL')}), mujoco {mujoco.__version__}, best of {repeat} =="
    )
    print(f"bare update_scene + Renderer.render        {fps_of['bare']:7.1f} frames/s")
    print(
        f"+ reference, trail, arrows, markers        {fps_of['extras']:7.1f} frames/s   ratio {fps_of['extras'] / fps_of['bare']:5.2f}"
    )
    print(
        f"+ text overlay (frames, no encoding)       {fps_of['frames']:7.1f} frames/s   ratio {fps_of['frames'] / fps_of['bare']:5.2f}"
    )
    print(
        f"video path: render_video (H.264 MP4)       {fps_of['video']:7.1f} frames/s   ratio {fps_of['video'] / fps_of['bare']:5.2f}"
        f"  (aim >= 0.8)"
    )


def _bench_reproduce() -> None:
    quadfl = [sys.executable, "-m", "quadfl.cli", "reproduce"]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    print("== quadfl reproduce (3 paper runs + analytic cross-check, figures, report) ==")
    with tempfile.TemporaryDirectory() as tmp:
        for label, extra in (("--no-video", ["--no-video"]), ("with video", [])):
            t0 = time.perf_counter()
            proc = subprocess.run(
                [*quadfl, "--out", str(Path(tmp) / label.strip("-").replace(" ", "-")), *extra],
                capture_output=True,
                text=True,
                env=env,
                cwd=ROOT,
            )
            wall = time.perf_counter() - t0
            tail = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else proc.stderr.strip()[-200:]
            print(f"quadfl reproduce {label:<11} {wall:7.1f} s wall (exit {proc.returncode}); {tail}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="960x540", help="WIDTHxHEIGHT (default 960x540, the video default)")
    parser.add_argument("--frames", type=int, default=240, help="frames per measurement (default 240: 8 s of video)")
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--camera", choices=("chase", "wide"), default="chase")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--scenario", default="sim1", help="built-in scenario name or TOML path (default sim1)")
    parser.add_argument(
        "--no-reproduce", action="store_true", help="skip the quadfl reproduce timings (about 3 minutes)"
    )
    args = parser.parse_args(argv)
    if _wrong_gl_backend():
        # mujoco is bound to a display backend already (imported before MUJOCO_GL was set): rerun clean.
        env = dict(os.environ, MUJOCO_GL="egl")
        return subprocess.call(
            [sys.executable, str(Path(__file__).resolve()), *(argv if argv is not None else sys.argv[1:])], env=env
        )
    os.environ.setdefault("MUJOCO_GL", "egl")
    import quadfl  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
    from quadfl.viz.render import parse_size

    _bench_frames(parse_size(args.size), args.frames, args.fps, args.camera, args.repeat, args.scenario)
    if not args.no_reproduce:
        _bench_reproduce()
    return 0


if __name__ == "__main__":
    sys.exit(main())
