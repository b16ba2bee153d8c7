"""A demo-like rerun recording opened in the real rerun viewer, and a screenshot of it.

Usage: python benchmarks/rrd_screenshot.py [--out out/rrd_screenshot] [--size 1600x1000] [--skip-record]

1. Records OUT/demo_like.rrd as `mjdrive demo` does (mjdrive.viz.rrd.RerunLogger through evaluate):
   one short_route episode of the expert with 256x144 cameras, then one of a second agent that
   sees 96x54 (the expert again, with steering noise, standing in for BC: the sizes are what
   matter to the viewer, and no checkpoint is needed).
2. Opens it in the rerun viewer (the `rerun` of this environment, the version the SDK wrote it
   with) under Xvfb with Mesa's software Vulkan driver (lavapipe), `--screenshot-to OUT/viewer.png`,
   and keeps the viewer's log in OUT/viewer.log.
3. Prints the log lines that name an error or a video/codec problem (none expected), the
   screenshot's size and how much of it is not background.

Needs `xvfb-run` and Mesa's Vulkan driver (Debian: apt-get install xvfb mesa-vulkan-drivers).
Look at the PNG: three camera panels with pictures, the 3-D view framing the route.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

LAVAPIPE = "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json"


def record(rrd: Path) -> None:
    from mjdrive.bench.evaluate import ExpertAgent, evaluate
    from mjdrive.viz.rrd import RerunLogger

    class SmallCameraAgent(ExpertAgent):
        """The expert with steering noise, reading 96x54 cameras (as BC at the fast preset)."""

        name = "agent96"
        camera_size = (96, 54)

    logger = RerunLogger(rrd=str(rrd))
    for agent, stochastic in ((ExpertAgent(), False), (SmallCameraAgent(), True)):
        logger.episode_prefix = agent.name
        evaluate(agent, ["short_route"], episodes=1, seed=0, stochastic=stochastic, logger=logger, progress=False)
    logger.log_error_map()
    logger.close()


def screenshot(rrd: Path, png: Path, size: str, timeout: float = 300) -> tuple[int, str]:
    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    xvfb = shutil.which("xvfb-run")
    if rerun is None or xvfb is None:
        raise SystemExit(f"needs the rerun viewer ({rerun or 'missing: pip install rerun-sdk'}) and xvfb-run "
                         f"({xvfb or 'missing: apt-get install xvfb mesa-vulkan-drivers'})")
    w, h = (int(x) for x in size.lower().split("x"))
    env = dict(os.environ)
    if Path(LAVAPIPE).exists():
        env["VK_ICD_FILENAMES"] = LAVAPIPE  # Mesa's CPU Vulkan: there is no GPU here
    if not os.environ.get("XDG_RUNTIME_DIR"):  # winit asks for one (containers often lack it)
        env["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="xdg-")
    png.unlink(missing_ok=True)
    cmd = [xvfb, "-a", "-s", f"-screen 0 {w + 64}x{h + 64}x24", rerun, "--renderer", "vulkan",
           "--window-size", size, "--screenshot-to", str(png), str(rrd)]
    # its own session: on a timeout the whole group goes (xvfb-run leaves Xvfb and the viewer
    # running when only it is killed)
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    try:
        out, _ = p.communicate(timeout=timeout)
        return p.returncode, out
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGTERM)
        out, _ = p.communicate()
        return -1, (out or "") + f"\n[timed out after {timeout:.0f} s]"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/rrd_screenshot")
    ap.add_argument("--size", default="1600x1000", help="viewer window, logical points")
    ap.add_argument("--skip-record", action="store_true", help="reuse OUT/demo_like.rrd")
    ap.add_argument("--timeout", type=float, default=300)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rrd, png = out / "demo_like.rrd", out / "viewer.png"
    if not (args.skip_record and rrd.exists()):
        record(rrd)
    print(f"recorded {rrd} ({rrd.stat().st_size / 1e6:.1f} MB)")
    rc, log = screenshot(rrd, png, args.size, args.timeout)
    log = re.sub(r"\x1b\[[0-9;]*m", "", log)  # the viewer colours its log
    (out / "viewer.log").write_text(log)
    # ERROR-level lines and any word of codecs (the issue's "video stream codec details ...
    # changed"); WARN lines (software rasterizer, locale, XSETTINGS) are expected under Xvfb
    bad = [line for line in log.splitlines()
           if re.search(r"\bERROR\b|^error:|(?i:codec|not supported|panicked)", line)]
    print(f"viewer exit status {rc}; {len(bad)} log lines naming an error or codec (in {out / 'viewer.log'})")
    for line in bad[:20]:
        print("   ", line[:300])
    if not png.exists():
        print(f"no screenshot was written to {png}")
        return 1
    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    background = np.median(img.reshape(-1, 3), axis=0)
    filled = float((np.abs(img - background).sum(-1) > 30).mean())
    print(f"wrote {png}: {img.shape[1]}x{img.shape[0]}, {filled:.0%} of pixels differ from the background")
    return 0 if rc == 0 and not bad else 1


if __name__ == "__main__":
    sys.exit(main())
