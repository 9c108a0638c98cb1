#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
# The viewer page in a real browser: `samor view` writes one self-contained HTML file that
# headless Chromium loads without a script error (the page reports itself in its title), whose
# screenshots are not blank and change between two times (#t=SECONDS opens it paused there);
# `samor transfer --view` writes one with source, target and result. Exits 77 (skipped, said
# loudly) when no Chromium is installed (tools/install_deps.sh installs it).
#
#   test_view.py SAMOR_BINARY
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zlib

samor = sys.argv[1]
browser = next((b for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)
if browser is None:
    print("SKIPPED: no Chromium (chromium, chromium-browser or google-chrome); tools/install_deps.sh installs it")
    sys.exit(77)
failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def run(*args, expect=0):
    p = subprocess.run(list(args), capture_output=True, text=True)
    if expect is not None and p.returncode != expect:
        print(f"'{' '.join(args)}' exited {p.returncode}, expected {expect}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    return p


def chrome(*args):
    home = tempfile.mkdtemp()
    try:
        return subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                               "--enable-logging=stderr", "--v=0", f"--user-data-dir={home}", *args],
                              capture_output=True, text=True, timeout=120)
    finally:
        shutil.rmtree(home, ignore_errors=True)


def png_pixels(path):
    """(width, height, rows of RGB(A) bytes) of an 8-bit, non-interlaced PNG."""
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, w = 8, b"", 0
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert depth == 8 and interlace == 0 and colour in (2, 6), "unsupported PNG"
            bpp = 3 if colour == 2 else 4
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw, stride, rows, prev = zlib.decompress(idat), w * bpp, [], bytearray(w * bpp)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b, c = prev[i], prev[i - bpp] if i >= bpp else 0
            if f == 1: line[i] = (line[i] + a) & 255
            elif f == 2: line[i] = (line[i] + b) & 255
            elif f == 3: line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line))
        prev = line
    return w, h, rows, bpp


def colours(path):
    w, h, rows, bpp = png_pixels(path)
    return {row[i:i + 3] for row in rows[::4] for i in range(0, w * bpp, 4 * bpp)}


with tempfile.TemporaryDirectory() as tmp:
    zoo = os.path.join(tmp, "zoo")
    run(samor, "zoo", "--out", zoo, "--count", "2", "--seed", "4")
    clips = sorted(os.path.join(zoo, f) for f in os.listdir(zoo) if f.endswith(".bvh"))
    page = os.path.join(tmp, "view.html")
    p = run(samor, "view", *clips, "--out", page)
    check(p.returncode == 0 and os.path.exists(page), "samor view writes a page")
    text = open(page, encoding="utf-8").read() if os.path.exists(page) else ""
    check("http://" not in text and "https://" not in text and "src=" not in text, "the page loads nothing from elsewhere")
    url = "file://" + page
    d = chrome("--dump-dom", url + "#t=0.5")
    check("<title>samor view: 2 clips</title>" in d.stdout, "Chromium runs the page's script to the end (title says 2 clips)")
    check("Uncaught" not in d.stderr and "<title>samor view error" not in d.stdout, "no script error in the console")
    shots = []
    for t in ("0.2", "1.4"):
        png = os.path.join(tmp, f"shot_{t}.png")
        chrome(f"--screenshot={png}", "--window-size=900,600", f"{url}#t={t}")
        shots.append(png)
    ok = all(os.path.exists(s) for s in shots)
    check(ok, "two screenshots written")
    if ok:
        c0 = colours(shots[0])
        check(len(c0) >= 6, f"the screenshot is not blank ({len(c0)} colours)")
        check(png_pixels(shots[0])[2] != png_pixels(shots[1])[2], "the pictures at 0.2 s and 1.4 s differ")
    # transfer --view: source, target and result on one page.
    tview = os.path.join(tmp, "transfer.html")
    p = run(samor, "transfer", "--source", clips[0], "--target", clips[1], "--out", os.path.join(tmp, "t.bvh"), "--view", tview)
    check(p.returncode == 0 and os.path.exists(tview), "transfer --view writes a page")
    d = chrome("--dump-dom", "file://" + tview)
    check("<title>samor view: 3 clips</title>" in d.stdout, "the transfer page shows source, target and result")
    # A page is refused where it would overwrite an input.
    p = run(samor, "view", clips[0], "--out", clips[0], expect=1)
    check(p.returncode == 1, "view refuses to overwrite its input")

if failures:
    print(f"{len(failures)} failed")
    sys.exit(1)
print("all passed")
