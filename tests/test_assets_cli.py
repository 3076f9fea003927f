"""`opacify assets list|check|fetch` on real files, with fetch against a local HTTP server on
127.0.0.1 that plays Poly Haven's and ambientCG's APIs (the JSON shapes generator.catalog.sources
encodes) and serves their files, honouring Range requests."""

from __future__ import annotations

import copy
import hashlib
import http.server
import io
import json
import socket
import subprocess
import sys
import threading
import urllib.parse
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
import yaml

from generator.catalog import fetch as catalog_fetch
from generator.catalog.check import check
from generator.catalog.fetch import RECORD, staging_dir
from generator.catalog.sources import Asset, plan
from generator.catalog.transfer import AssetRefused, RemoteFile
from generator.cli import main
from generator.recipe import VESSEL_KINDS, recipe_from_dict
from generator.scene.set import pbr, surfaces

# ---------------------------------------------------------------------------------------------
# files the fake sites serve


def hdr_bytes(width: int = 16) -> bytes:
    sky = np.linspace(0.1, 4.0, width * width // 2 * 3, dtype=np.float32).reshape(width // 2, width, 3)
    ok, data = cv2.imencode(".hdr", sky)
    assert ok
    return data.tobytes()


def image_bytes(ext: str, value: int) -> bytes:
    ok, data = cv2.imencode(ext, np.full((8, 8, 3), value, np.uint8))
    assert ok
    return data.tobytes()


def zip_bytes(members: dict[str, bytes], compression: int = zipfile.ZIP_STORED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


class FakeSite:
    """Routes -> bodies (bytes, or a callable of the query for JSON); logs each request's path and
    Range header; `cut[path] = n` makes the next answer on `path` stop after n bytes."""

    def __init__(self):
        self.routes, self.cut, self.log = {}, {}, []
        site = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                url = urllib.parse.urlsplit(self.path)
                site.log.append((url.path, self.headers.get("Range")))
                body = site.routes.get(url.path)
                if body is None:
                    self.send_error(404, "Not Found")
                    return
                if callable(body):
                    body = json.dumps(body(urllib.parse.parse_qs(url.query))).encode()
                self._send(url.path, body)

            def _send(self, path, body):
                start = int(self.headers["Range"].split("=")[1].rstrip("-")) if self.headers.get("Range") else 0
                self.send_response(206 if start else 200)
                if start:
                    self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
                self.send_header("Content-Length", str(len(body) - start))
                self.end_headers()
                self.wfile.write(body[start : start + site.cut.pop(path, len(body))])

            def log_message(self, *args):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True).start()

    def file_gets(self, path):
        return [rng for p, rng in self.log if p == path]

    def close(self):
        self.server.shutdown()
        self.server.server_close()


def polyhaven(site: FakeSite, replace: dict[str, bytes] | None = None) -> dict[str, bytes]:
    """An HDRI `sky` and a texture `planks` at /ph, files by path in `replace` served (and listed,
    size and md5) instead; returns the served files by path."""
    served = {"/dl/hdri/sky_1k.hdr": hdr_bytes()}
    for i, token in enumerate(("diff", "rough", "nor_gl", "nor_dx", "disp", "arm")):
        served[f"/dl/tex/planks_{token}_1k.jpg"] = image_bytes(".jpg", 40 * i)
    served |= replace or {}
    site.routes.update(served)

    def entry(path, md5=None):
        return {"url": site.url + path, "size": len(served[path]), "md5": md5 or hashlib.md5(served[path]).hexdigest()}

    maps = {"Diffuse": "diff", "Rough": "rough", "nor_gl": "nor_gl", "nor_dx": "nor_dx", "Displacement": "disp"}
    files = {
        "sky": {"hdri": {"1k": {"hdr": entry("/dl/hdri/sky_1k.hdr")}}, "tonemapped": {}},
        "planks": {key: {"1k": {"jpg": entry(f"/dl/tex/planks_{t}_1k.jpg")}} for key, t in maps.items()}
        | {"arm": {"1k": {"jpg": entry("/dl/tex/planks_arm_1k.jpg")}}, "blend": {"1k": {"blend": {"url": "x"}}}},
    }
    for asset_id, tree in files.items():
        site.routes[f"/ph/files/{asset_id}"] = lambda q, tree=tree: tree
    listing = {
        "hdris": {
            "sky": {"name": "Clear Sky", "tags": ["outdoor", "sunny"], "categories": ["skies"], "download_count": 9}
        },
        "textures": {"planks": {"name": "Wood Planks", "tags": ["wood"], "categories": ["floor"], "download_count": 3}},
    }
    site.routes["/ph/assets"] = lambda q: listing[q["t"][0]]
    return served


def ambientcg(site: FakeSite, archive: bytes | None = None) -> bytes:
    """A material `Bricks001` at /acg (1K-JPG zip, or `archive` listed and served as it); returns the zip."""
    if archive is None:
        tokens = ("Color", "Roughness", "NormalGL", "NormalDX")
        maps = {f"Bricks001_1K-JPG_{m}.jpg": image_bytes(".jpg", 30 * i + 20) for i, m in enumerate(tokens)}
        archive = zip_bytes(maps | {"Bricks001.png": image_bytes(".png", 9), "Bricks001_1K-JPG.mtlx": b"<materialx/>"})
    site.routes["/dl/acg/Bricks001_1K-JPG.zip"] = archive
    asset = {
        "assetId": "Bricks001",
        "displayName": "Bricks 001",
        "downloadFolders": {
            "default": {
                "downloadFiletypeCategories": {
                    "zip": {
                        "downloads": [
                            {
                                "attribute": "1K-JPG",
                                "downloadLink": site.url + "/dl/acg/Bricks001_1K-JPG.zip",
                                "fileName": "Bricks001_1K-JPG.zip",
                                "size": len(archive),
                            }
                        ]
                    }
                }
            }
        },
    }

    def full_json(q):
        wanted = q.get("id", [""])[0].split(",") if "id" in q else None
        return {"foundAssets": [asset] if wanted is None or "Bricks001" in wanted else [], "numberOfResults": 1}

    site.routes["/acg/full_json"] = full_json
    return archive


@pytest.fixture
def site():
    site = FakeSite()
    yield site
    site.close()


def fetch(site, out, *args):
    source = args[0]
    base = site.url + ("/ph" if source == "polyhaven" else "/acg")
    return main(["assets", "fetch", *args, "--out", str(out), "--api-url", base, "--timeout", "5"])


def files_under(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


# ---------------------------------------------------------------------------------------------
# list


def test_list_shows_the_families_and_vessel_kinds(capsys):
    assert main(["assets", "list", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    families = yaml.safe_load(surfaces.LIBRARY.read_text())
    assert list(data["material_families"]) == list(families) and len(families) == 12
    assert data["material_families"]["wood"]["covers"] == families["wood"]["covers"]
    assert data["vessel_kinds"] == list(VESSEL_KINDS)
    assert {"box", "torus", "bottle"} <= set(data["distractor_shapes"])
    assert data["container_kinds"] == ["tray", "bin", "box"]
    assert all(ref.startswith("blender:studiolights/world/") for ref in data["blender_hdris"])

    assert main(["assets", "list"]) == 0
    table = capsys.readouterr().out
    assert all(name in table for name in [*families, *VESSEL_KINDS])


def test_list_with_a_recipe_counts_its_folders(tmp_path, capsys):
    hdris, meshes = tmp_path / "hdris", tmp_path / "meshes"
    hdris.mkdir(), meshes.mkdir()
    (hdris / "a.hdr").write_bytes(hdr_bytes())
    (hdris / "b.hdr").write_bytes(hdr_bytes())
    trimesh.creation.box(extents=[0.05, 0.05, 0.1]).export(meshes / "box.obj")
    good_folder(tmp_path / "pbr")  # one complete set (and a mesh and an HDRI the PBR scan ignores)
    recipe = {
        "environment": {"folders": ["hdris"]},
        "transparent": {"mesh_folders": ["meshes"], "user_mesh_probability": 0.5},
        "surfaces": {"pbr_folders": ["pbr"]},
    }
    (tmp_path / "r.yaml").write_text(yaml.safe_dump(recipe))
    assert main(["assets", "list", "--recipe", str(tmp_path / "r.yaml"), "--json"]) == 0
    folders = {f["field"]: f for f in json.loads(capsys.readouterr().out)["recipe_folders"]}
    assert folders["environment.folders.0"]["count"] == 2 and folders["environment.folders.0"]["kind"] == "hdri"
    assert folders["transparent.mesh_folders.0"]["count"] == 1
    assert folders["surfaces.pbr_folders.0"]["count"] == 1 and folders["surfaces.pbr_folders.0"]["kind"] == "pbr"


# ---------------------------------------------------------------------------------------------
# check


def good_folder(folder: Path) -> Path:
    (folder / "meshes").mkdir(parents=True)
    trimesh.creation.box(extents=[0.05, 0.05, 0.1]).export(folder / "meshes" / "cube.obj")
    trimesh.creation.icosphere(subdivisions=2, radius=0.04).export(folder / "meshes" / "ball.ply")
    (folder / "sky.hdr").write_bytes(hdr_bytes())
    (folder / "oak").mkdir()
    for token, value in (("diff", 90), ("rough", 160), ("nor_gl", 128)):
        (folder / "oak" / f"oak_{token}_1k.png").write_bytes(image_bytes(".png", value))
    return folder


def test_check_a_good_folder_finds_nothing(tmp_path, capsys):
    folder = good_folder(tmp_path / "good")
    assert check(folder) == []
    assert main(["assets", "check", str(folder)]) == 0
    err = capsys.readouterr().err
    assert "meshes: 2, HDRIs: 1, complete PBR sets: 1; errors: 0, warnings: 0" in " ".join(err.split())


def test_check_reports_one_line_per_broken_asset(tmp_path, capsys):
    folder = good_folder(tmp_path / "bad")
    (folder / "meshes" / "broken.ply").write_bytes(b"ply\nformat nonsense\n")
    (folder / "dark.hdr").write_bytes(b"#?RADIANCE\nnot really an image")
    (folder / "tile").mkdir()
    (folder / "tile" / "tile_diff_1k.png").write_bytes(image_bytes(".png", 50))
    (folder / "tile" / "tile_nor_gl_1k.png").write_bytes(image_bytes(".png", 128))
    (folder / "oak" / "oak_rough_1k.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    empty = tmp_path / "empty"
    empty.mkdir()

    problems = check(folder)
    assert [p.severity for p in problems] == ["error"] * 4, problems
    named = {Path(p.path).name: p.message for p in problems}
    assert set(named) == {"broken.ply", "dark.hdr", "tile", "oak_rough_1k.png"}
    assert "roughness" in named["tile"] and "HDR" in named["dark.hdr"]
    assert "does not decode" in named["oak_rough_1k.png"]

    assert main(["assets", "check", str(folder), str(empty), str(tmp_path / "missing")]) == 1
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 6, lines  # one per problem, never wrapped
    for name in ("broken.ply", "dark.hdr", "tile", "oak_rough_1k.png", "empty: no asset files", "missing: does not"):
        assert sum(name in ln for ln in lines) == 1, (name, lines)


def test_check_warns_about_open_meshes_and_odd_scale(tmp_path, capsys):
    folder = tmp_path / "odd"
    folder.mkdir()
    box = trimesh.creation.box(extents=[50, 50, 100])  # millimetres
    box.export(folder / "mm.obj")
    open_box = trimesh.Trimesh(box.vertices / 1000, box.faces[:-2])  # one side missing
    open_box.export(folder / "open.obj")
    trimesh.creation.box(extents=[0.05, 0.05, 0.1]).export(folder / "soup.stl")  # STL: one vertex per corner
    problems = {Path(p.path).name: p for p in check(folder)}
    assert problems["mm.obj"].severity == "warning" and "millimetres" in problems["mm.obj"].message
    assert problems["open.obj"].severity == "warning" and "not watertight" in problems["open.obj"].message
    assert problems["soup.stl"].severity == "info" and "repaired on load" in problems["soup.stl"].message
    assert main(["assets", "check", str(folder)]) == 0  # warnings do not fail ...
    assert main(["assets", "check", str(folder), "--strict"]) == 1  # ... unless asked to
    capsys.readouterr()


# ---------------------------------------------------------------------------------------------
# fetch


def test_fetch_polyhaven_hdri_then_skip_it(site, tmp_path, capsys):
    served = polyhaven(site)
    out = tmp_path / "hdris"
    assert fetch(site, out, "polyhaven", "sky") == 0
    assert files_under(out) == ["sky_1k.hdr"]
    assert (out / "sky_1k.hdr").read_bytes() == served["/dl/hdri/sky_1k.hdr"]
    assert not staging_dir(out).exists()
    assert check(out) == []
    recipe = recipe_from_dict({"environment": {"folders": ["hdris"]}}, base_dir=tmp_path)  # a recipe can name it
    assert recipe.environment.folders == [out.resolve()]

    assert fetch(site, out, "polyhaven", "--query", "sunny sky", "--limit", "1") == 0  # found, verified, skipped
    assert "already complete" in capsys.readouterr().err
    assert len(site.file_gets("/dl/hdri/sky_1k.hdr")) == 1


def test_fetch_polyhaven_texture_set(site, tmp_path):
    polyhaven(site)
    out = tmp_path / "pbr"
    assert fetch(site, out, "polyhaven", "planks", "--type", "textures") == 0
    names = [f"planks_1k-jpg/planks_{t}_1k.jpg" for t in ("diff", "disp", "nor_gl", "rough")]
    assert files_under(out) == sorted([*names, f"planks_1k-jpg/{RECORD}"])  # no DX normal, no packed arm
    sets, problems = pbr.find_sets(out)
    assert [s.name for s in sets] == ["planks"] and problems == []
    assert check(out) == []


def test_fetch_ambientcg_unzips_the_maps(site, tmp_path):
    ambientcg(site)
    out = tmp_path / "pbr"
    assert fetch(site, out, "ambientcg", "Bricks001") == 0
    folder = out / "Bricks001_1K-JPG"
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        [RECORD, *(f"Bricks001_1K-JPG_{m}.jpg" for m in ("Color", "NormalDX", "NormalGL", "Roughness"))]
    )
    assert not staging_dir(out).exists()  # the zip is gone
    (complete,) = pbr.find_sets(out)[0]
    assert complete.normal_convention == "gl"
    assert fetch(site, out, "ambientcg", "--query", "bricks", "--limit", "1") == 0
    assert len(site.file_gets("/dl/acg/Bricks001_1K-JPG.zip")) == 1  # verified by its record, not fetched again


def test_fetch_resumes_a_truncated_part_with_a_range_request(site, tmp_path):
    served = polyhaven(site)["/dl/hdri/sky_1k.hdr"]
    out = tmp_path / "hdris"
    part = staging_dir(out) / "sky_1k.hdr.part"
    part.parent.mkdir(parents=True)
    part.write_bytes(served[:100])
    assert fetch(site, out, "polyhaven", "sky") == 0
    assert site.file_gets("/dl/hdri/sky_1k.hdr") == ["bytes=100-"]
    assert (out / "sky_1k.hdr").read_bytes() == served and not part.exists()


def test_a_connection_cut_keeps_the_part_for_the_next_run(site, tmp_path, capsys):
    served = polyhaven(site)["/dl/hdri/sky_1k.hdr"]
    out = tmp_path / "hdris"
    site.cut["/dl/hdri/sky_1k.hdr"] = 64
    assert fetch(site, out, "polyhaven", "sky") == 4
    err = " ".join(capsys.readouterr().err.split())
    assert f"{site.url}/dl/hdri/sky_1k.hdr: connection lost after 64 bytes" in err and "run the same command" in err
    assert files_under(out) == []  # nothing under a final name
    assert (staging_dir(out) / "sky_1k.hdr.part").stat().st_size == 64
    assert fetch(site, out, "polyhaven", "sky") == 0
    assert site.file_gets("/dl/hdri/sky_1k.hdr") == [None, "bytes=64-"]
    assert (out / "sky_1k.hdr").read_bytes() == served


def test_an_md5_mismatch_leaves_nothing(site, tmp_path, capsys):
    served = polyhaven(site)
    good = served["/dl/hdri/sky_1k.hdr"]
    site.routes["/dl/hdri/sky_1k.hdr"] = good[:-1] + bytes([good[-1] ^ 0xFF])  # same size, one byte flipped
    out = tmp_path / "hdris"
    assert fetch(site, out, "polyhaven", "sky") == 4
    err = " ".join(capsys.readouterr().err.split())
    assert f"{site.url}/dl/hdri/sky_1k.hdr: md5 " in err and hashlib.md5(good).hexdigest() in err
    assert files_under(out) == [] and not staging_dir(out).exists()


def test_a_set_enters_out_whole_or_not_at_all(site, tmp_path, capsys):
    served = polyhaven(site)
    rough = "/dl/tex/planks_rough_1k.jpg"
    site.routes[rough] = served[rough][::-1]  # same size, wrong bytes
    out = tmp_path / "pbr"
    assert fetch(site, out, "polyhaven", "planks", "--type", "textures") == 4
    assert f"{site.url}{rough}: md5 " in " ".join(capsys.readouterr().err.split())
    assert files_under(out) == []  # the maps that did verify wait in the staging folder
    site.routes[rough] = served[rough]
    assert fetch(site, out, "polyhaven", "planks", "--type", "textures") == 0
    assert len(site.file_gets("/dl/tex/planks_diff_1k.jpg")) == 1 and len(site.file_gets(rough)) == 2
    assert pbr.find_sets(out)[1] == [] and not staging_dir(out).exists()
    (out / "planks_1k-jpg" / "planks_rough_1k.jpg").write_bytes(b"changed")
    assert fetch(site, out, "polyhaven", "planks", "--type", "textures") == 2  # never overwritten
    assert "is not a complete download of polyhaven planks" in " ".join(capsys.readouterr().err.split())


def test_unknown_assets_resolutions_and_formats_are_exit_2(site, tmp_path, capsys):
    polyhaven(site)
    ambientcg(site)
    out = tmp_path / "x"
    assert fetch(site, out, "polyhaven", "nope") == 2
    assert "Poly Haven has no asset 'nope'" in " ".join(capsys.readouterr().err.split())
    assert fetch(site, out, "polyhaven", "sky", "--resolution", "4k") == 2
    assert "no 4k hdr HDRI" in " ".join(capsys.readouterr().err.split())
    assert fetch(site, out, "ambientcg", "Bricks999") == 2
    assert "ambientCG has no material 'Bricks999'" in " ".join(capsys.readouterr().err.split())
    assert fetch(site, out, "ambientcg", "Bricks001", "--format", "exr") == 2
    assert fetch(site, out, "polyhaven") == 2  # neither ids nor --query
    assert not out.exists()


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_server_is_one_line_naming_the_url(tmp_path):
    api = f"http://127.0.0.1:{closed_port()}"
    out = tmp_path / "hdris"
    proc = subprocess.run(
        [sys.executable, "-m", "generator.cli", "assets", "fetch", "polyhaven", "sky", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
        env={"OPACIFY_POLYHAVEN_API": api, "PATH": "/usr/bin:/bin", "COLUMNS": "300"},
    )
    assert proc.returncode == 4, proc.stderr
    assert proc.stderr.strip() == f"{api}/files/sky: connection refused: is the server up, is the URL right?"
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# fetch: what the server sends may be hostile (its listing describes it, size and md5 match)

ACG_ZIP = "/dl/acg/Bricks001_1K-JPG.zip"


def refused(site, capsys, url_path: str, *parts: str) -> None:
    """The one error line of a refused asset (exit 4 was checked by the caller) names the URL and
    holds each of `parts`."""
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "refused" in ln]  # not the progress bar
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"{site.url}{url_path}: ") and lines[0].endswith("; nothing of it was installed")
    assert all(part in lines[0] for part in parts), lines[0]


def nothing_left(out: Path) -> None:
    assert files_under(out) == [] and not staging_dir(out).exists()


def maps_of(data: dict[str, bytes]) -> dict[str, bytes]:
    return {f"Bricks001_1K-JPG_{m}.jpg": d for m, d in data.items()}


def test_a_zip_over_the_unpack_cap_is_refused_from_its_directory(site, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(catalog_fetch, "MAX_UNPACKED_BYTES", 64 << 10, raising=False)
    zeros = bytes(30 << 10)  # stored, 1:1: only the total is over the (lowered) cap
    ambientcg(site, zip_bytes(maps_of({"Color": zeros, "Roughness": zeros, "NormalGL": zeros})))
    out = tmp_path / "pbr"

    def no_unpack(*args, **kwargs):
        pytest.fail("a member was unpacked: the central directory was not checked first")

    monkeypatch.setattr(zipfile.ZipFile, "open", no_unpack)
    assert fetch(site, out, "ambientcg", "Bricks001") == 4
    refused(
        site,
        capsys,
        ACG_ZIP,
        "Bricks001 refused: its maps unpack to 90.0 KiB (92160 bytes), ",
        "over the cap of 64.0 KiB (65536 bytes), the absolute cap",
    )
    nothing_left(out)


def test_a_map_that_expands_over_100_to_1_is_refused(site, tmp_path, capsys):
    bomb = zip_bytes(maps_of({"Color": bytes(2 << 20), "Roughness": b"r", "NormalGL": b"n"}), zipfile.ZIP_DEFLATED)
    assert len(bomb) < 10 << 10
    ambientcg(site, bomb)
    out = tmp_path / "pbr"
    assert fetch(site, out, "ambientcg", "Bricks001") == 4
    refused(
        site,
        capsys,
        ACG_ZIP,
        "Bricks001_1K-JPG_Color.jpg expands ",
        " to 2097152 bytes), over the cap of 100:1 per map",
    )
    nothing_left(out)


def test_many_small_flat_maps_are_capped_by_the_listed_zip_size(site, tmp_path, capsys):
    maps = maps_of({m: bytes(900 << 10) for m in ("Color", "Roughness", "NormalGL", "NormalDX")})  # under the floor
    archive = zip_bytes(maps, zipfile.ZIP_DEFLATED)
    ambientcg(site, archive)
    out = tmp_path / "pbr"
    assert fetch(site, out, "ambientcg", "Bricks001") == 4
    refused(
        site,
        capsys,
        ACG_ZIP,
        "its maps unpack to 3.5 MiB (3686400 bytes), ",
        f"over the cap of {(20 * len(archive)) / 1024:.1f} KiB ({20 * len(archive)} bytes), 20x the zip's listed size",
    )
    nothing_left(out)


def test_a_lying_central_directory_is_refused_and_leaves_nothing(site, tmp_path, capsys):
    real = zip_bytes(maps_of({"Color": bytes(256 << 10), "Roughness": b"r", "NormalGL": b"n"}), zipfile.ZIP_DEFLATED)
    (info, *_) = zipfile.ZipFile(io.BytesIO(real)).infolist()
    lying = bytearray(real)
    for signature, offset in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):  # uncompressed size: local, central
        at = real.index(signature) + offset
        assert int.from_bytes(real[at : at + 4], "little") == info.file_size
        lying[at : at + 4] = (1000).to_bytes(4, "little")
    ambientcg(site, bytes(lying))
    out = tmp_path / "pbr"
    assert fetch(site, out, "ambientcg", "Bricks001") == 4
    assert "the zip is damaged" in capsys.readouterr().err
    nothing_left(out)


def test_copy_member_stops_at_what_the_directory_states(tmp_path):
    """A zipfile that yields more than its directory states (other versions, other readers) is cut
    there: the counting does not trust the reader."""
    archive = tmp_path / "a.zip"
    archive.write_bytes(zip_bytes({"x_Color.jpg": bytes(3 << 20)}))
    asset = Asset("ambientcg", "X", "pbr", "x", (RemoteFile("http://h/x.zip", "x.zip"),), archive=True)
    with zipfile.ZipFile(archive) as zf:
        (info,) = zf.infolist()
        real = copy.copy(info)
        info.file_size = 1 << 20  # what the directory states; the reader reads the real 3 MiB
        zf.open = lambda _info: zipfile.ZipFile.open(zf, real)
        with pytest.raises(AssetRefused, match="x_Color.jpg unpacks past the 1048576 bytes"):
            catalog_fetch._copy_member(asset, zf, info, tmp_path / "x_Color.jpg", 1 << 30, "the absolute cap")
    assert (tmp_path / "x_Color.jpg").stat().st_size <= 1 << 20


def test_an_html_page_saved_as_hdr_is_refused(site, tmp_path, capsys):
    page = b"<!DOCTYPE html><html><body>Please log in to the hotel Wi-Fi</body></html>\n"
    polyhaven(site, replace={"/dl/hdri/sky_1k.hdr": page})  # its md5 and size listed: they match
    out = tmp_path / "hdris"
    assert fetch(site, out, "polyhaven", "sky") == 4
    refused(site, capsys, "/dl/hdri/sky_1k.hdr", "polyhaven sky refused: sky_1k.hdr does not decode as HDR")
    nothing_left(out)


def test_a_text_file_saved_as_jpg_is_refused(site, tmp_path, capsys):
    rough = "/dl/tex/planks_rough_1k.jpg"
    polyhaven(site, replace={rough: b"roughness: 0.5\n"})
    out = tmp_path / "pbr"
    assert fetch(site, out, "polyhaven", "planks", "--type", "textures") == 4
    refused(site, capsys, rough, "polyhaven planks refused: planks_rough_1k.jpg does not decode as JPG")
    nothing_left(out)  # the maps that did decode are gone too: the set was refused

    good = {m: image_bytes(".jpg", 60) for m in ("Color", "Roughness")}
    ambientcg(site, zip_bytes(maps_of(good | {"NormalGL": b"not an image"})))
    assert fetch(site, out, "ambientcg", "Bricks001") == 4
    refused(site, capsys, ACG_ZIP, "ambientcg Bricks001 refused: Bricks001_1K-JPG_NormalGL.jpg does not decode as JPG")
    nothing_left(out)


def test_a_good_set_under_a_lowered_cap_still_installs(site, tmp_path):
    archive = ambientcg(site)
    out = tmp_path / "pbr"
    unpacked = sum(i.file_size for i in zipfile.ZipFile(io.BytesIO(archive)).infolist() if "_1K-JPG_" in i.filename)
    bricks = plan("ambientcg", "textures", ["Bricks001"], None, 1, "1k", None, site.url + "/acg", 5.0)
    (done,) = catalog_fetch.fetch(bricks, out, 5.0, max_unpacked=unpacked)
    assert done.status == "fetched" and check(out) == [] and not staging_dir(out).exists()
    with pytest.raises(
        AssetRefused,
        match=rf"unpack to .* \({unpacked} bytes\), over the cap of .* \({unpacked - 1} bytes\), the absolute cap;",
    ):
        catalog_fetch.fetch(bricks, tmp_path / "other", 5.0, max_unpacked=unpacked - 1)
    nothing_left(tmp_path / "other")
