"""The `opacify` argument parser and `main`: parse, run one command, map errors to exit codes."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rich.markup import escape

from generator.benchmark.config import SHIPPED_MODEL
from generator.cli import commands
from generator.cli.console import console
from generator.dataset import lock
from generator.labels.polarization import PolarizationUnavailable
from generator.recipe import RecipeError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="opacify", description="render datasets from recipes; check, repair, export and benchmark them"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for add_parser in (
        _add_run_parser,
        _add_validate_parser,
        _add_add_parser,
        _add_eval_parser,
        _add_info_parser,
        _add_verify_parser,
        _add_doctor_parser,
        _add_export_parser,
        _add_view_parser,
        _add_report_parser,
        _add_benchmark_parser,
        _add_complete_parser,
        _add_assets_parser,
    ):
        add_parser(sub)
    return parser


def _add_run_parser(sub) -> None:
    """`opacify run RECIPE --out DIR|URL`: render, resumable, on a pool or Ray."""
    run = sub.add_parser("run", help="render a recipe into a dataset folder (resumable)")
    run.add_argument("recipe", type=Path)
    run.add_argument(
        "--out",
        type=_path_or_url,
        required=True,
        help="dataset folder, or an fsspec URL (s3://bucket/prefix, gs://..., file:///abs/path)",
    )
    run.add_argument(
        "--staging",
        type=Path,
        help="with a URL --out: the local folder samples and shards are staged "
        "in before upload (default: a cache folder named after the URL)",
    )
    run.add_argument(
        "--recycle-after",
        type=int,
        default=0,
        metavar="N",
        help="re-create each worker's Blender session after N renders, to bound its memory "
        "(default 0: never); outputs are unchanged",
    )
    run.add_argument("--samples", type=int, help="override the recipe's sample count")
    run.add_argument("--seed", type=int, help="override the recipe's seed")
    run.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel renderer processes (default 1), or Ray actors with --backend ray "
        "(default: cluster CPUs // --num-cpus-per-worker)",
    )
    run.add_argument(
        "--backend",
        choices=["process", "ray"],
        default="process",
        help="process: a process pool on this machine; ray: Ray actors on a cluster (pip install .[ray])",
    )
    run.add_argument(
        "--address",
        help="Ray cluster to join: auto, HOST:PORT or ray://HOST:10001 "
        "(default: $RAY_ADDRESS, else a local Ray instance)",
    )
    run.add_argument(
        "--num-cpus-per-worker",
        type=float,
        default=None,
        help="Ray: CPUs reserved per actor = its Cycles threads (default 1)",
    )
    run.add_argument(
        "--num-gpus-per-worker",
        type=float,
        default=None,
        help="Ray: GPUs reserved per actor (default 0; set with render.device gpu)",
    )
    run.add_argument("--shard", type=int, help="render only job SHARD of --num-shards (0-based)")
    run.add_argument("--num-shards", type=int, help="number of jobs the shard plan is split over")
    run.add_argument("--overwrite", action="store_true", help="replace an existing dataset in --out")
    run.add_argument(
        "--keep-failed",
        action="store_true",
        help="do not render again the samples that failed in earlier runs (default: retry them)",
    )
    run.add_argument("--resolution", metavar="WxH", help="override render.width x render.height")
    run.add_argument(
        "--device",
        choices=["cpu", "gpu"],
        help="override render.device: gpu renders Cycles on "
        "OptiX/CUDA/HIP/oneAPI and Mitsuba on cuda when present, else the CPU with a warning",
    )
    run.add_argument("--render-samples", type=int, help="override render.samples (Cycles samples per pixel)")
    run.add_argument(
        "--progress",
        choices=["bar", "jsonl"],
        default="bar",
        help="progress as a bar on stderr, or JSON lines on stdout (for the add-on and tools)",
    )


def _add_validate_parser(sub) -> None:
    """`opacify validate RECIPE`: the recipe's checks, and a dry run of its first scenes."""
    validate = sub.add_parser("validate", help="check a recipe without rendering")
    validate.add_argument("recipe", type=Path)
    validate.add_argument(
        "--dry-run", type=int, default=1, metavar="N", help="also sample the first N scene descriptions (no render)"
    )


def _add_add_parser(sub) -> None:
    """`opacify add DIR --outputs ...`: new modalities from a dataset's stored scenes."""
    add = sub.add_parser("add", help="add modalities to an existing dataset from its stored scenes")
    add.add_argument("dir", type=_path_or_url, help="dataset folder or fsspec URL")
    add.add_argument(
        "--staging",
        type=Path,
        help="with a URL: the local folder shards are rewritten in before upload (default: the one "
        "`opacify run` stages that URL in)",
    )
    add.add_argument(
        "--outputs",
        nargs="+",
        required=True,
        metavar="OUTPUT",
        help="modalities to add: stokes, plane_distance, linear_exr",
    )


def _add_eval_parser(sub) -> None:
    """`opacify eval PRED_DIR DIR`: depth predictions against a dataset's ground truth."""
    ev = sub.add_parser("eval", help="score depth predictions against a dataset's ground truth")
    ev.add_argument("pred_dir", type=Path, help="one <key>.npy / .exr (metres) or .png (uint16 mm) per sample")
    ev.add_argument("dir", type=_path_or_url, help="Opacify dataset folder or fsspec URL")
    ev.add_argument(
        "--region",
        choices=["tr", "obj", "all", "non_tr", "every"],
        default="every",
        help="report this region (tr = transparent M_tr, obj = objects, all = valid image)",
    )
    ev.add_argument(
        "--align",
        choices=["median", "scale", "scale_shift"],
        default=None,
        help="align relative-depth predictions before scoring",
    )
    ev.add_argument(
        "--aggregate",
        choices=["image", "pixel"],
        default="image",
        help="mean of per-image metrics (the papers') or pooled over all pixels",
    )
    ev.add_argument("--json", type=Path, help="write the metrics here (default PRED_DIR/metrics.json)")


def _add_info_parser(sub) -> None:
    """`opacify info DIR`: what a dataset holds."""
    info = sub.add_parser("info", help="summarize a dataset folder")
    info.add_argument("dir", type=_path_or_url, help="dataset folder or fsspec URL")
    info.add_argument("--json", action="store_true", help="print machine-readable JSON")


def _add_verify_parser(sub) -> None:
    """`opacify verify DIR`: every shard against the manifest (or the manifest rebuilt)."""
    verify = sub.add_parser("verify", help="re-check every shard against the manifest")
    verify.add_argument("dir", type=_path_or_url, help="dataset folder or fsspec URL")
    verify.add_argument(
        "--rebuild-manifest",
        action="store_true",
        help="first rebuild manifest.json and .opacify/shards/ from the shard tars alone",
    )
    verify.add_argument(
        "--recipe", type=Path, help="with --rebuild-manifest: the recipe, when DIR/.opacify/recipe.json is gone"
    )


def _add_doctor_parser(sub) -> None:
    """`opacify doctor DIR`: each problem with the command that repairs it."""
    doctor = sub.add_parser("doctor", help="say what is wrong with a dataset folder and the command that repairs it")
    doctor.add_argument("dir", type=_path_or_url, help="dataset folder or fsspec URL")


def _add_export_parser(sub) -> None:
    """`opacify export DIR --format F OUT`: another tool's layout, with the exporters' own options."""
    export = sub.add_parser("export", help="write a dataset in another tool's layout (transcg, cleargrasp, ...)")
    export.add_argument("dir", type=_path_or_url, help="Opacify dataset folder or fsspec URL")
    export.add_argument("--format", required=True, help="exporter name (generator.export.EXPORTERS)")
    export.add_argument("out", type=Path, help="output folder (local)")
    export.add_argument("--overwrite", action="store_true", help="replace an earlier export in OUT")
    cn = export.add_argument_group("controlnet (training triplets, see docs/training.md)")
    cn.add_argument("--size", type=int, help="square crop size in pixels (default 512)")
    cn.add_argument("--margin", type=float, help="context margin around BBox(M_obj), fraction of its long side (0.1)")
    cn.add_argument("--prompt", help="prompt template with {trigger} and {category}")
    cn.add_argument("--trigger", help="trigger token in the prompt (default opcfy)")
    cn.add_argument("--mask-aug", type=Path, metavar="YAML", help="MaskAugmentation parameters (YAML/JSON file)")
    cn.add_argument(
        "--mask-aug-strength", type=float, help="perturb M_tr with default MaskAugmentation at this strength"
    )
    cn.add_argument("--seed", type=int, help="seed of the mask augmentation (default 0)")
    coco = export.add_argument_group("coco, yolo (instance segmentation, see docs/dataset-format.md)")
    coco.add_argument("--images", choices=["transparent", "opaque", "both"], help="which render(s) to export")
    coco.add_argument("--min-visible-px", type=int, help="leave out instances with fewer visible pixels (default 1)")
    coco.add_argument(
        "--categories", type=Path, metavar="YAML", help="category map {name: id}: only these are annotated"
    )


def _add_view_parser(sub) -> None:
    """`opacify view DIR --out PNG`: a contact sheet."""
    view = sub.add_parser("view", help="contact sheet of a dataset (PNG)")
    view.add_argument("dir", type=_path_or_url, help="dataset folder or fsspec URL")
    view.add_argument("--samples", type=int, default=16, help="rows (samples) in the sheet")
    view.add_argument("--tile-height", type=int, default=128, help="tile height in pixels")
    view.add_argument("--out", type=Path, required=True, help="PNG file to write")


def _add_report_parser(sub) -> None:
    """`opacify report DIR --out HTML`: the self-contained HTML report."""
    report = sub.add_parser("report", help="static self-contained HTML report of a dataset")
    report.add_argument("dir", type=_path_or_url, help="dataset folder or fsspec URL")
    report.add_argument("--out", type=Path, required=True, help="HTML file to write")
    report.add_argument("--samples", type=int, default=64, help="samples shown in the contact sheets")


def _add_benchmark_parser(sub) -> None:
    """`opacify benchmark depth-completion | segmentation`: train or load a reference network, score it on real
    frames."""
    bench = sub.add_parser("benchmark", help="measure sim-to-real: train a reference model, score it on real frames")
    bench_sub = bench.add_subparsers(dest="benchmark", required=True)
    dc = bench_sub.add_parser(
        "depth-completion",
        help="train the reference depth-completion U-Net on Opacify data, score it on real RGB-D frames",
        description="Train the reference network (RGB + raw depth -> depth) on an Opacify dataset and score "
        "it, the raw sensor and hole filling on real frames (ClearGrasp or TransCG layout). Needs .[train].",
    )
    dc.add_argument(
        "--train", type=_path_or_url, metavar="DATASET", help="Opacify dataset (folder or fsspec URL) with depth_raw"
    )
    dc.add_argument(
        "--compare",
        type=_path_or_url,
        nargs="+",
        metavar="DATASET",
        help="two or more datasets: train one model on each (same budget and seed), report them side by side",
    )
    dc.add_argument(
        "--model",
        type=Path,
        nargs="+",
        metavar="MODEL_PT",
        help="eval only: score trained model files (a run's model.pt, or the shipped one) without training",
    )
    dc.add_argument("--real", type=Path, required=True, metavar="REAL_DIR", help="ClearGrasp real or TransCG folder")
    dc.add_argument("--out", type=Path, default=Path("benchmark/depth_completion"), help="run folder (resumable)")
    dc.add_argument("--size", default="320x180", metavar="WxH", help="the model's image size (default 320x180)")
    dc.add_argument("--steps", type=int, default=2000, help="training steps per model (default 2000)")
    dc.add_argument("--batch", type=int, default=8, help="batch size (default 8)")
    dc.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate, cosine-decayed (default 1e-3)")
    dc.add_argument("--width", type=int, default=16, help="U-Net channels at full resolution (default 16)")
    dc.add_argument("--tr-weight", type=float, default=4.0, help="extra L1 weight on the transparent region (4)")
    dc.add_argument("--architecture", choices=["gated", "residual"], default="gated", help="network (default gated)")
    dc.add_argument("--no-augment", action="store_true", help="no off-glass dropout / camera-look augmentation")
    dc.add_argument("--val-frames", type=int, default=48, help="held-out frames that select the checkpoint (48)")
    dc.add_argument("--seed", type=int, default=0, help="initialisation, batches and augmentation (default 0)")
    dc.add_argument("--limit", type=int, help="train on the first N samples of each dataset")
    dc.add_argument("--checkpoint-every", type=int, default=250, metavar="STEPS", help="checkpoint interval")
    dc.add_argument("--split", choices=["test", "train", "all"], default="test", help="TransCG split to score")
    dc.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    dc.add_argument("--overwrite", action="store_true", help="start over instead of resuming from OUT")
    seg = bench_sub.add_parser(
        "segmentation",
        help="train a reference glass-segmentation U-Net on Opacify RGB, score it on real frames' transparent masks",
        description="Train a U-Net (RGB -> glass mask) on an Opacify dataset's transparent.png and mask_tr and score "
        "it on real frames (ClearGrasp or TransCG layout): IoU, precision, recall and boundary F, next to "
        "predicting no glass and a colour-difference threshold fitted on the held-out synthetic frames. "
        "Needs .[train].",
    )
    seg.add_argument(
        "--train", type=_path_or_url, metavar="DATASET", help="Opacify dataset (folder or fsspec URL) with mask_tr"
    )
    seg.add_argument(
        "--compare",
        type=_path_or_url,
        nargs="+",
        metavar="DATASET",
        help="two or more datasets: train one network on each (same budget and seed), report them side by side",
    )
    seg.add_argument(
        "--model",
        type=Path,
        nargs="+",
        metavar="MODEL_PT",
        help="eval only: score segmentation model files (a run's NAME/model.pt) without training",
    )
    seg.add_argument("--real", type=Path, required=True, metavar="REAL_DIR", help="ClearGrasp real or TransCG folder")
    seg.add_argument("--out", type=Path, default=Path("benchmark/segmentation"), help="run folder (resumable)")
    seg.add_argument("--size", default="320x180", metavar="WxH", help="the model's image size (default 320x180)")
    seg.add_argument("--steps", type=int, default=1500, help="training steps per network (default 1500)")
    seg.add_argument("--batch", type=int, default=8, help="batch size (default 8)")
    seg.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate, cosine-decayed (default 1e-3)")
    seg.add_argument("--width", type=int, default=16, help="U-Net channels at full resolution (default 16)")
    seg.add_argument("--dice-weight", type=float, default=1.0, help="soft Dice next to the cross-entropy (1)")
    seg.add_argument("--no-augment", action="store_true", help="no camera-look augmentation (colour, blur, JPEG)")
    seg.add_argument(
        "--val-frames", type=int, default=48, help="held-out frames: select the checkpoint, fit the colour baseline"
    )
    seg.add_argument("--seed", type=int, default=0, help="initialisation, batches and augmentation (default 0)")
    seg.add_argument("--limit", type=int, help="train on the first N samples of each dataset")
    seg.add_argument("--checkpoint-every", type=int, default=250, metavar="STEPS", help="checkpoint interval")
    seg.add_argument("--split", choices=["test", "train", "all"], default="test", help="TransCG split to score")
    seg.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    seg.add_argument("--overwrite", action="store_true", help="start over instead of resuming from OUT")


def _add_complete_parser(sub) -> None:
    """`opacify complete`: a trained depth-completion network on the user's own RGB-D frames."""
    complete = sub.add_parser(
        "complete",
        help="complete raw depth on your RGB-D frames with a trained network (the shipped one by default)",
        description="Complete the raw depth of every frame in IN_DIR (ClearGrasp layout, TransCG layout, or "
        "rgb/NAME.png + depth/NAME.png uint16 mm with intrinsics.json) into OUT_DIR, at each frame's own size: "
        "uint16 millimetre PNGs and/or float32 metre EXRs. Needs .[train] (PyTorch).",
    )
    complete.add_argument("in_dir", type=Path, metavar="IN_DIR")
    complete.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    complete.add_argument("--model", type=Path, default=SHIPPED_MODEL, help="a model.pt (default: the shipped one)")
    complete.add_argument("--format", choices=["png", "exr", "both"], default="png", help="what to write (png)")
    complete.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    complete.add_argument("--overwrite", action="store_true", help="replace an earlier output in OUT_DIR")


def _add_assets_parser(sub) -> None:
    """`opacify assets list|check|fetch` (docs/assets.md)."""
    assets = sub.add_parser("assets", help="what recipes draw from: list it, check a folder, fetch HDRIs / PBR sets")
    assets_sub = assets.add_subparsers(dest="assets", required=True)
    ls = assets_sub.add_parser("list", help="material families, vessel kinds, shapes, HDRIs (and a recipe's folders)")
    ls.add_argument("--recipe", type=Path, help="also list this recipe's user folders and what they hold")
    ls.add_argument("--json", action="store_true", help="print machine-readable JSON")
    check = assets_sub.add_parser("check", help="validate user asset folders: meshes, HDRIs, PBR sets")
    check.add_argument("folders", type=Path, nargs="+", metavar="FOLDER")
    check.add_argument("--json", action="store_true", help="print the problems as JSON")
    check.add_argument("--strict", action="store_true", help="exit 1 on warnings too (default: errors only)")
    fetch = assets_sub.add_parser(
        "fetch",
        help="download HDRIs / PBR sets from Poly Haven or ambientCG into a folder recipes can name",
        description="Download through the sites' public APIs: resumable, size- and md5-checked, "
        "nothing half-written in OUT. HDRIs go to environment.folders, PBR sets to surfaces.pbr_folders.",
    )
    fetch.add_argument("source", choices=["polyhaven", "ambientcg"])
    fetch.add_argument("ids", nargs="*", metavar="ID", help="asset ids (e.g. studio_small_09, Bricks001)")
    fetch.add_argument("--type", choices=["hdris", "textures"], help="polyhaven: hdris (default) or textures")
    fetch.add_argument("--query", help="instead of ids: words to search for (id, name, tags)")
    fetch.add_argument("--limit", type=int, default=10, help="with --query: at most this many assets (default 10)")
    fetch.add_argument("--resolution", choices=["1k", "2k", "4k"], default="1k", help="default 1k")
    fetch.add_argument(
        "--format", help="hdr|exr for HDRIs (default hdr); jpg|png (Poly Haven also exr) for PBR maps (default jpg)"
    )
    fetch.add_argument("--out", type=Path, required=True, help="folder to write into (created)")
    fetch.add_argument(
        "--api-url",
        help="API base URL (default https://api.polyhaven.com, https://ambientcg.com/api/v2; "
        "also $OPACIFY_POLYHAVEN_API, $OPACIFY_AMBIENTCG_API)",
    )
    fetch.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the server (default 30)")


def _path_or_url(text: str):
    """A local folder (Path), or an fsspec URL kept as a string (Path would fold its "//")."""
    from generator.dataset.target import Target, is_url  # noqa: PLC0415 - the dataset layer loads for a dataset argument only

    if not is_url(text):
        return Path(text)
    try:
        Target(text)  # an unknown protocol, or its driver (s3fs, gcsfs, ...) not installed
    except (ImportError, ValueError) as err:
        raise argparse.ArgumentTypeError(f"{text}: {err}") from None
    return text


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command line, for provenance records
    try:
        command = {
            "run": commands.cmd_run,
            "validate": commands.cmd_validate,
            "add": commands.cmd_add,
            "info": commands.cmd_info,
            "verify": commands.cmd_verify,
            "doctor": commands.cmd_doctor,
            "export": commands.cmd_export,
            "view": commands.cmd_view,
            "report": commands.cmd_report,
            "eval": commands.cmd_eval,
            "benchmark": commands.cmd_benchmark,
            "complete": commands.cmd_complete,
            "assets": commands.cmd_assets,
        }
        return command[args.command](args)
    except (RecipeError, PolarizationUnavailable) as err:  # user text: escaped, never read as rich markup
        console.print(f"[red]{escape(str(err))}[/red]", highlight=False)
        return 2
    except lock.DatasetLocked as err:  # `opacify add` while another writer holds the folder (run catches its own)
        console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
        return 2
    except KeyboardInterrupt:
        console.print("[yellow]interrupted: finished samples are kept; re-run the same command to resume[/yellow]")
        return 130
    except OSError as err:  # dataset.StorageError: disk full, quota, read-only target
        if args.command != "run":
            raise
        console.print(f"[red]storage error: {escape(str(err))}[/red]", highlight=False)
        return 3
