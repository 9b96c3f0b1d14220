#!/usr/bin/env python3
"""Screenshot of a Rerun recording as a user sees it: ``rerun FILE --web-viewer`` in Chromium.

    tools/rerun_screenshot.py RECORDING.rrd OUT.png [--size 1600x1000] [--dark] [--timeout 90]

A docs tool (docs/rerun.md), not a test dependency. It needs, besides the project's venv
(``rerun`` on PATH, e.g. ``source /work/wtenv.sh .`` or ``.venv/bin`` first):

    apt-get install -y xvfb chromium imagemagick      # Xvfb, Chromium, ImageMagick's import

It starts a private X server (Xvfb, a free display), ``rerun FILE --web-viewer`` bound to
127.0.0.1 on free ports, and Chromium in kiosk mode on that display, with WebGL on
SwiftShader (software: headless Chromium and Chromium without SwiftShader do not render
the viewer here). It captures the screen every few seconds once the viewer has had time to
load, and keeps the first capture that equals the two before it (the viewer has settled).
Everything stays on loopback; the three processes are ended by their ids. Exit 0 when the
PNG was written, 1 when the viewer did not settle within --timeout, 2 on bad input.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote

CHROMIUM_FLAGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                  "--window-position=0,0", "--kiosk")
FIRST_CAPTURE_S = 15.0     # the viewer loads the wasm and the recording before this
CAPTURE_EVERY_S = 4.0
SETTLED_CAPTURES = 3       # this many equal captures in a row: the viewer has settled


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_xvfb(size: str) -> tuple[subprocess.Popen, str]:
    """Xvfb on a display it picks itself (-displayfd); returns it and ':N'."""
    read, write = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", f"{size}x24",
                             "-nolisten", "tcp"], pass_fds=(write,), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as pipe:
        number = pipe.readline().strip()
    if not number:
        raise RuntimeError("Xvfb did not start")
    return proc, f":{number}"


def stop(proc: subprocess.Popen | None) -> None:
    """End one process we started (its whole process group), by its id."""
    if proc is None or proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=5)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def capture(display: str, path: Path) -> bytes:
    subprocess.run(["import", "-display", display, "-window", "root", str(path)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return path.read_bytes()


def screenshot(recording: Path, out: Path, size: str, timeout: float, dark: bool = False) -> bool:
    width, height = size.split("x")
    work = Path(tempfile.mkdtemp(prefix="rerun-shot-"))
    xvfb = viewer = browser = None
    try:
        xvfb, display = start_xvfb(size)
        grpc, web = free_port(), free_port()
        env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
        env["BROWSER"] = "true"             # rerun must not open a browser of its own
        viewer = subprocess.Popen(["rerun", str(recording), "--web-viewer", "--bind", "127.0.0.1",
                                   "--port", str(grpc), "--web-viewer-port", str(web)],
                                  env=env, start_new_session=True,
                                  stdout=open(work / "rerun.log", "w"), stderr=subprocess.STDOUT)
        source = quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        url = f"http://127.0.0.1:{web}/?url={source}&renderer=webgl"
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", web), timeout=1).close()
                break
            except OSError:
                time.sleep(0.3)
        flags = [*CHROMIUM_FLAGS, *(["--force-dark-mode"] if dark else [])]
        browser = subprocess.Popen(["chromium", *flags, f"--window-size={width},{height}",
                                    f"--user-data-dir={work / 'profile'}", url],
                                   env={**env, "DISPLAY": display}, start_new_session=True,
                                   stdout=open(work / "chromium.log", "w"),
                                   stderr=subprocess.STDOUT)
        time.sleep(FIRST_CAPTURE_S)
        previous, equal = b"", 0
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            shot = capture(display, work / "shot.png")
            equal = equal + 1 if shot == previous else 1
            if equal >= SETTLED_CAPTURES:
                out.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(work / "shot.png", out)
                return True
            previous = shot
            time.sleep(CAPTURE_EVERY_S)
        return False
    finally:
        for proc in (browser, viewer, xvfb):
            stop(proc)
        shutil.rmtree(work, ignore_errors=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--size", default="1600x1000", help="screen WIDTHxHEIGHT [px]")
    parser.add_argument("--dark", action="store_true",
                        help="the browser prefers a dark theme (the viewer follows it)")
    parser.add_argument("--timeout", type=float, default=90.0,
                        help="seconds to wait for the viewer to settle")
    args = parser.parse_args(argv)
    if not args.recording.is_file():
        print(f"rerun_screenshot: error: {args.recording}: no such file", file=sys.stderr)
        return 2
    missing = [tool for tool in ("rerun", "Xvfb", "chromium", "import") if not shutil.which(tool)]
    if missing:
        print(f"rerun_screenshot: error: not found: {', '.join(missing)} (see this script's "
              "docstring for what to install)", file=sys.stderr)
        return 2
    try:
        width, height = (int(v) for v in args.size.split("x"))
    except ValueError:
        width = height = 0
    if width <= 0 or height <= 0:
        print(f"rerun_screenshot: error: --size {args.size!r} is not WIDTHxHEIGHT",
              file=sys.stderr)
        return 2
    if not screenshot(args.recording, args.out, args.size, args.timeout, args.dark):
        print(f"rerun_screenshot: error: the viewer did not settle within {args.timeout:g} s",
              file=sys.stderr)
        return 1
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
