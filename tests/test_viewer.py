"""Contact sheet and HTML report (on the synthetic dataset and, in the render tier, on real renders); the
report is opened in headless Chromium."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import time
import urllib.request

import numpy as np
import pytest

from generator.image_codecs import decode_png
from generator.report import html as report
from generator.report import viewer


def test_view_cli_writes_sheet(tiny_dataset, tmp_path):
    from generator.cli import main

    recipe, folder, decoded = tiny_dataset
    out = tmp_path / "sheet.png"
    assert main(["view", str(folder), "--samples", "16", "--tile-height", "72", "--out", str(out)]) == 0
    sheet = decode_png(out.read_bytes())
    n, cols, th = len(decoded), len(viewer.BASE_COLUMNS), 72
    tw = round(recipe.render.width * th / recipe.render.height)
    assert sheet.shape == (
        viewer.GAP + n * (th + viewer.LABEL_H + viewer.GAP),
        viewer.GAP + cols * (tw + viewer.GAP),
        3,
    )
    assert sheet.std() > 20
    # each tile shows what it should: row 0, column 0 is the transparent image scaled 1:1 (tile = render height)
    y, x = viewer.GAP + viewer.LABEL_H, viewer.GAP
    np.testing.assert_array_equal(sheet[y : y + th, x : x + tw], decoded[0]["transparent"])
    depth_tile = sheet[y : y + th, x + 4 * (tw + viewer.GAP) : x + 4 * (tw + viewer.GAP) + tw]
    assert ((depth_tile.max(-1) == 0) == (decoded[0]["depth"] == 0)).all()  # black exactly where no surface
    assert main(["view", str(tmp_path / "missing"), "--out", str(tmp_path / "x.png")]) == 2


def test_colour_maps():
    aolp = np.array([[0.0, np.pi / 2]], np.float32)
    rgb = viewer.colorize_aolp(aolp, np.ones_like(aolp))
    assert rgb[0, 0, 0] > 200 and rgb[0, 1, 2] > 150  # hue 0 = red, hue pi/2 = cyan-ish
    dolp = viewer.colorize_dolp(np.array([[0.0, 1.0]], np.float32))
    assert not (dolp[0, 0] == dolp[0, 1]).all()
    assert (
        viewer.tiles(
            {
                "__key__": "k",
                "dolp": np.zeros((2, 2), np.float32),
                "aolp": np.zeros((2, 2), np.float32),
                "meta": {"objects": []},
            }
        )[0][0]
        == "DoLP"
    )


def test_report_collects_statistics(tiny_dataset, tmp_path):
    _, folder, decoded = tiny_dataset
    out = tmp_path / "report.html"
    stats = report.report(folder, out)
    assert stats["keys"] == [s["__key__"] for s in decoded]
    assert stats["modalities"]["depth"]["dtype"] == "float32" and stats["modalities"]["mask_obj"]["dtype"] == "uint16"
    frac = [float((s["mask_tr"] > 0).mean()) for s in decoded]
    assert stats["transparent_fraction"] == pytest.approx(frac)
    ior = [m["ior"] for s in decoded for o in s["meta"]["objects"] for m in o["materials"] if m["transparent"]]
    assert sorted(stats["ior"]) == pytest.approx(sorted(ior))
    assert all(t["render_transparent_s"] > 0 for t in stats["timings"])
    page = out.read_text()
    assert "http://" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "") and "https://" not in page
    assert "<script" not in page and page.count("<img") == stats["sheets"] + 8


# --------------------------------------------------------------------------- headless Chromium


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


class _CDP:
    """A minimal Chrome DevTools Protocol client over one page target (websocket-client)."""

    def __init__(self, ws_url: str):
        import websocket

        self.ws = websocket.create_connection(ws_url, timeout=30, suppress_origin=True)
        self.next_id, self.events = 0, []

    def call(self, method: str, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_for(self, method: str, timeout: float = 30):
        end = time.time() + timeout
        while time.time() < end:
            if any(e.get("method") == method for e in self.events):
                return
            self.events.append(json.loads(self.ws.recv()))
        raise TimeoutError(method)


@pytest.mark.slow
def test_report_in_headless_chromium(synthetic, tmp_path):
    pytest.importorskip("websocket")
    browser = _chromium()
    if browser is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install -y chromium)")
    _, folder, decoded = synthetic
    page = tmp_path / "report.html"
    report.report(folder, page)
    profile = tmp_path / "profile"
    proc = subprocess.Popen(
        [
            browser,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-extensions",
            f"--user-data-dir={profile}",
            "--remote-debugging-port=0",
            "--window-size=1400,1000",
            "about:blank",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        port_file = profile / "DevToolsActivePort"
        for _ in range(300):
            if port_file.exists() and len(port_file.read_text().splitlines()) >= 2:
                break
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            time.sleep(0.1)
        port = int(port_file.read_text().splitlines()[0])
        targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10).read())
        target = next(t for t in targets if t["type"] == "page")
        cdp = _CDP(target["webSocketDebuggerUrl"])
        for domain in ("Page", "Runtime", "Log", "Network"):
            cdp.call(f"{domain}.enable")
        cdp.call("Page.navigate", url=page.as_uri())
        cdp.wait_for("Page.loadEventFired")
        time.sleep(0.3)  # let late console messages arrive
        result = cdp.call(
            "Runtime.evaluate",
            returnByValue=True,
            expression="""JSON.stringify({
            images: Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth, i.naturalHeight]),
            title: document.title, height: document.documentElement.scrollHeight})""",
        )
        info = json.loads(result["result"]["value"])
        cdp.call("Runtime.evaluate", expression="1")  # flush pending events
        errors = [
            e
            for e in cdp.events
            if (e.get("method") == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "assert"))
            or e.get("method") == "Runtime.exceptionThrown"
            or (e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")
            or e.get("method") == "Network.loadingFailed"
        ]
        requests = [e["params"]["request"]["url"] for e in cdp.events if e.get("method") == "Network.requestWillBeSent"]
        cdp.call("Emulation.setScrollbarsHidden", hidden=True)  # a page taller than 8000 px keeps its width
        cdp.call(
            "Emulation.setDeviceMetricsOverride",
            width=1400,
            height=min(info["height"], 8000),
            deviceScaleFactor=1,
            mobile=False,
        )
        shot = cdp.call("Page.captureScreenshot", format="png", captureBeyondViewport=True)
        artifact = tmp_path / "report_screenshot.png"
        artifact.write_bytes(base64.b64decode(shot["data"]))
        print(f"screenshot: {artifact}")
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert not errors, errors
    assert all(u.startswith(("file://", "data:")) for u in requests), requests  # nothing from the network
    assert info["title"].startswith("Opacify report")
    assert len(info["images"]) >= 8
    broken = [i for i in info["images"] if not (i[1] and i[2] > 0 and i[3] > 0)]
    assert not broken, broken
    sheet = decode_png(artifact.read_bytes())
    assert sheet.shape[1] == 1400 and sheet.shape[0] > 1000 and sheet.std() > 10
