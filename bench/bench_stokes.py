"""Mitsuba polarization samples against Stokes noise: what `polarization.samples` buys.

    python bench/bench_stokes.py [--recipe recipes/polarization_bottles.yaml] [--scenes 2]
        [--resolution 320x240] [--reference-spp 2048] [--spp 16,32,64,128,256]

For the first view of N scenes it renders a Mitsuba reference (--reference-spp, a seed other than the
sample's, so its noise is independent), then the Stokes images at each spp of the grid with the
sample's own seed, and the Cycles pair once at the recipe's own setting. Per spp it prints Mitsuba's
seconds per sample (scene loading included, as in a run), its share of the sample's render time next
to that Cycles pair, and the noise against the reference where the reference's DoLP > 0.1 (and S0 is
lit): the RMS error of DoLP, the mean absolute AoLP error in degrees (modulo 180), and S0's relative
RMS error. Mitsuba's independent sampler has no denoiser and no adaptive stopping, so the errors fall
as 1/sqrt(spp); the table says where a further doubling stops paying. The reference's own noise only
adds to each error, so they are upper bounds. The last row is the floor a real polarization camera
sets: the same errors for the reference's four polarizer intensities (0/45/90/135) exposed as the
pipeline exposes the Cycles image and given shot and read noise at the middle of the recipe's
`camera.sensor.noise` ranges (generator/imaging/sensor.py). Render noise well under it is time spent on
detail the sensor does not resolve.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "bench")]

from bench_quality import at_resolution, with_render  # noqa: E402

from generator.imaging import exposure, sensor, tone  # noqa: E402
from generator.labels.polarization import POLARIZER_ANGLES_DEG, aolp, dolp, polarizer_images  # noqa: E402
from generator.render.base import LABELS, RGB_PAIR  # noqa: E402
from generator.scene import sampling  # noqa: E402
from generator.scene.assets import DatasetStore  # noqa: E402

POLARIZED = 0.1  # DoLP above which AoLP is defined well enough to score


def stokes_errors(stokes: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """DoLP RMS, AoLP mean |error| (degrees) and S0 relative RMS where the reference is polarized."""
    s0, s1, s2 = (stokes[..., i] for i in range(3))
    r0, r1, r2 = (reference[..., i] for i in range(3))
    ref_dolp = dolp(r0, r1, r2)
    where = (ref_dolp > POLARIZED) & (r0 > 1e-3 * max(float(r0.max()), 1e-12))
    if not where.any():
        return {"dolp_rms": np.nan, "aolp_deg": np.nan, "s0_rel": np.nan, "share": 0.0}
    turn = aolp(s1, s2)[where] - aolp(r1, r2)[where]
    turn = (turn + np.pi / 2) % np.pi - np.pi / 2  # AoLP is an axis: 179 deg is 1 deg from 0
    return {
        "dolp_rms": float(np.sqrt(np.mean(np.square(dolp(s0, s1, s2)[where] - ref_dolp[where])))),
        "aolp_deg": float(np.degrees(np.mean(np.abs(turn)))),
        "s0_rel": float(np.sqrt(np.mean(np.square(s0[where] - r0[where]))) / np.mean(r0[where])),
        "share": float(where.mean()),
    }


def sensor_stokes(reference: np.ndarray, scale: float, full_well: float, read_noise: float, seed: int):
    """The mono Stokes images a DoFP polarization sensor measures of `reference` (shot + read noise)."""
    rng = np.random.default_rng(seed)
    s0, s1, s2 = (reference[..., i] * scale for i in range(3))
    noisy = {}
    for name, image in polarizer_images(s0, s1, s2).items():
        noisy[name] = image + sensor.noise_sigma(image, full_well, read_noise) * rng.standard_normal(image.shape)
    i0, i45, i90, i135 = (noisy[f"I{d}"] for d in POLARIZER_ANGLES_DEG)
    measured = np.stack([(i0 + i45 + i90 + i135) / 2, i0 - i90, i45 - i135, np.zeros_like(i0)], -1)
    return (measured / scale).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipe", default=str(ROOT / "recipes" / "polarization_bottles.yaml"))
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--resolution", default="320x240", help="WxH, or 'native' for the recipe's own")
    parser.add_argument("--reference-spp", type=int, default=2048)
    parser.add_argument("--spp", type=lambda s: [int(v) for v in s.split(",")], default=[16, 32, 64, 128, 256])
    args = parser.parse_args()
    from generator.render.cycles.session import CyclesRenderer  # bpy and mitsuba only when it runs
    from generator.render.mitsuba.stokes import MitsubaRenderer

    recipe = at_resolution(args.recipe, args.resolution)
    p = recipe.polarization
    spps = sorted(set(args.spp) | {p.samples})
    rows = {spp: {"seconds": [], "dolp_rms": [], "aolp_deg": [], "s0_rel": [], "share": []} for spp in spps}
    rows["sensor"] = {k: [] for k in rows[spps[0]] if k != "seconds"}
    full_well, read_noise = (
        np.mean(recipe.camera.sensor.noise.full_well_e),
        np.mean(recipe.camera.sensor.noise.read_noise_e),
    )
    white = tone.linear_white(recipe.camera.tone)
    cycles_s = []
    with tempfile.TemporaryDirectory() as scratch:
        store, cycles = DatasetStore(scratch), CyclesRenderer(scratch)
        mitsuba = {
            spp: MitsubaRenderer(scratch, p.spectral, spp, p.max_depth, recipe.render.device, p.variant)
            for spp in [args.reference_spp, *spps]
        }

        for scene in range(args.scenes):
            desc = sampling.describe(recipe, sampling.sample_scene(recipe, scene, store), 0)
            raw = cycles.render(desc, frozenset({LABELS, RGB_PAIR}))
            cycles_s.append(raw.timings["render_transparent_s"] + raw.timings["render_opaque_s"])
            reference = mitsuba[args.reference_spp].render(with_render(desc, seed=desc.render.seed ^ 1)).stokes
            scale = exposure.meter(raw.transparent, recipe.camera.exposure, 0.0, white)["scale"]
            measured = sensor_stokes(reference, scale, full_well, read_noise, scene)
            for key, value in stokes_errors(measured, reference).items():
                rows["sensor"][key].append(value)
            for spp in spps:
                result = mitsuba[spp].render(desc)
                rows[spp]["seconds"].append(result.seconds)
                for key, value in stokes_errors(result.stokes, reference).items():
                    rows[spp][key].append(value)
            print(f"scene {scene}: reference and {len(spps)} spp rendered", file=sys.stderr, flush=True)
        cycles.close()
        for renderer in mitsuba.values():
            renderer.close()
    pair = float(np.mean(cycles_s))
    print(
        f"{Path(args.recipe).name} at {recipe.render.width}x{recipe.render.height}, {args.scenes} scenes, "
        f"Mitsuba reference {args.reference_spp} spp (independent seed), max_depth {p.max_depth}; "
        f"Cycles pair at the recipe's setting {pair:.2f} s; scored where reference DoLP > {POLARIZED}\n"
    )
    print("| Mitsuba spp | s / sample | share of render time | DoLP RMS error | AoLP mean error (deg) | S0 rel. RMS |")
    print("| --- | --- | --- | --- | --- | --- |")
    for spp, r in rows.items():
        m = {k: float(np.nanmean(v)) for k, v in r.items()}
        if spp == "sensor":
            name, time = f"sensor noise ({full_well:.0f} e- full well, {read_noise:.2f} e- read)", "- | -"
        else:
            name = f"{spp} (recipe)" if spp == p.samples else str(spp)
            time = f"{m['seconds']:.2f} | {m['seconds'] / (m['seconds'] + pair):.0%}"
        print(
            f"| {name} | {time} | {m['dolp_rms']:.4f} | {m['aolp_deg']:.2f} | {m['s0_rel']:.4f} |",
            flush=True,
        )
    scored = np.mean([v for r in rows.values() for v in r["share"]])
    print(f"\nscored pixels: {scored:.1%} of the frame")


if __name__ == "__main__":
    main()
