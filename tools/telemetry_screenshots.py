#!/usr/bin/env python3
"""How docs/telemetry_rerun_web.png and docs/mirror_viewer.png were made (needs Xvfb and Chromium).

    apt-get install -y xvfb chromium
    Xvfb :99 -screen 0 1600x900x24 -nolisten tcp &
    DISPLAY=:99 python tools/telemetry_screenshots.py --out docs

1. `g1run --lockstep` drives the mirror with a turning command for `--duration` s, its MuJoCo
   window open on the X display (tracking camera) and `--rerun save:` recording; the display is
   grabbed every `--grab-every-s` s (a frame mid-drive was picked by eye).
2. The recording is cut at `--cut-s` of loop time (mid-drive: the end of a run is the damped
   stop), served by the bundled viewer with `--serve-web --bind 127.0.0.1` and analytics off,
   and headless Chromium (software WebGL) takes the screenshot after `--load-s` s.
PNGs are reduced to a 256-colour palette (each well under 300 KB).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np


def run_and_grab(out: Path, rrd: Path, *, duration_s: float, every_s: float) -> list[Path]:
    """A lockstep run (real time starves a mirror that renders in software) with its window grabbed."""
    from PIL import ImageGrab

    cmd = [
        sys.executable,
        "-m",
        "g1runtime.cli.run",
        "--lockstep",
        "--policy",
        "policies/seated.onnx",
        "--command",
        "0.4,0,0.3",
        "--autostart",
        "--duration",
        str(duration_s),
        "--rerun",
        f"save:{rrd}",
    ]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL)
    frames = []
    try:
        while proc.poll() is None:
            time.sleep(every_s)
            frame = out / f"mirror_{len(frames):03d}.png"
            ImageGrab.grab(xdisplay=os.environ["DISPLAY"]).save(frame)
            frames.append(frame)
    finally:
        proc.wait(timeout=duration_s + 300)
    return frames


def cut(rrd: Path, cut_rrd: Path, *, cut_s: float, sim_scene: bool = True) -> None:
    """The recording up to `cut_s` of loop time, and its layout as a .rbl beside it."""
    import pyarrow.compute as pc
    from rerun.chunk import Chunk, RrdReader

    from g1runtime.telemetry import APPLICATION_ID
    from g1runtime.telemetry.blueprint import build_blueprint

    limit = np.timedelta64(int(cut_s * 1e9), "ns")

    def keep(chunk):
        batch = chunk.to_record_batch()
        if chunk.is_static or "loop_time" not in batch.schema.names:
            return [chunk]
        mask = pc.less_equal(batch.column("loop_time"), limit)
        kept = batch.filter(mask)
        return Chunk.from_record_batch(kept) if kept.num_rows else []

    RrdReader(rrd).stream().flat_map(keep).write_rrd(cut_rrd, application_id=APPLICATION_ID, recording_id="screenshot")
    build_blueprint(sim_scene=sim_scene).save(APPLICATION_ID, cut_rrd.with_suffix(".rbl"))


async def _cdp_screenshot(url: str, png: Path, *, wait_s: float, size: tuple[int, int], port: int) -> None:
    import websockets

    profile = tempfile.mkdtemp(prefix="chromium-")
    chrome = subprocess.Popen(
        [
            "chromium",
            "--headless=new",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--ignore-gpu-blocklist",
            f"--remote-debugging-port={port}",
            "--remote-debugging-address=127.0.0.1",
            f"--user-data-dir={profile}",
            f"--window-size={size[0]},{size[1]}",
            "about:blank",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        for _ in range(200):
            try:
                tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json"))
                page = next(t for t in tabs if t["type"] == "page")
                break
            except (OSError, StopIteration):
                time.sleep(0.2)
        async with websockets.connect(page["webSocketDebuggerUrl"], max_size=None) as ws:
            counter = 0

            async def call(method: str, **params):
                nonlocal counter
                counter += 1
                await ws.send(json.dumps({"id": counter, "method": method, "params": params}))
                while True:
                    msg = json.loads(await ws.recv())
                    if msg.get("id") == counter:
                        return msg.get("result", msg)

            await call(
                "Emulation.setDeviceMetricsOverride", width=size[0], height=size[1], deviceScaleFactor=1, mobile=False
            )
            await call("Page.navigate", url=url)
            await asyncio.sleep(wait_s)
            shot = await call("Page.captureScreenshot", format="png")
            png.write_bytes(base64.b64decode(shot["data"]))
    finally:
        chrome.terminate()
        chrome.wait(10)
        shutil.rmtree(profile, ignore_errors=True)


def web_screenshot(cut_rrd: Path, png: Path, *, load_s: float) -> None:
    from g1runtime.telemetry.viewer import (
        LOOPBACK,
        free_loopback_port,
        rerun_executable,
        viewer_env,
        write_opt_out_config,
    )

    work = Path(tempfile.mkdtemp(prefix="g1shot-"))
    write_opt_out_config(work / "config")
    grpc, web, cdp = free_loopback_port(), free_loopback_port(), free_loopback_port()
    server = subprocess.Popen(
        [
            rerun_executable(),
            "--serve-web",
            "--bind",
            LOOPBACK,
            "--port",
            str(grpc),
            "--web-viewer-port",
            str(web),
            str(cut_rrd),
            str(cut_rrd.with_suffix(".rbl")),
        ],
        env=viewer_env(work / "config"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(3.0)
        source = urllib.parse.quote(f"rerun+http://{LOOPBACK}:{grpc}/proxy", safe="")
        asyncio.run(
            _cdp_screenshot(f"http://{LOOPBACK}:{web}/?url={source}", png, wait_s=load_s, size=(1600, 900), port=cdp)
        )
    finally:
        server.terminate()
        server.wait(10)
        shutil.rmtree(work, ignore_errors=True)


def shrink(raw: Path, png: Path, *, crop: tuple[int, int, int, int] | None = None) -> None:
    from PIL import Image

    image = Image.open(raw).convert("RGB")
    if crop is not None:
        image = image.crop(crop)
    image.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(png, optimize=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("docs"))
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--grab-every-s", type=float, default=2.0)
    p.add_argument("--cut-s", type=float, default=13.0)
    p.add_argument("--load-s", type=float, default=90.0)
    p.add_argument("--rrd", type=Path, help="use this recording instead of running g1run (no MuJoCo grab)")
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="g1shots-"))
    rrd = a.rrd or work / "run.rrd"
    if a.rrd is None:
        frames = run_and_grab(work, rrd, duration_s=a.duration, every_s=a.grab_every_s)
        print(f"{len(frames)} frames of the MuJoCo window in {work}: pick one (shrink() it into {a.out})")
    cut(rrd, work / "cut.rrd", cut_s=a.cut_s)
    web_screenshot(work / "cut.rrd", work / "web_raw.png", load_s=a.load_s)
    shrink(work / "web_raw.png", a.out / "telemetry_rerun_web.png")
    for name in ("mirror_viewer.png", "telemetry_rerun_web.png"):
        if (a.out / name).exists():
            print(f"{a.out / name}: {(a.out / name).stat().st_size // 1024} KB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
