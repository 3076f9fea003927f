"""`opacify` command line: run, validate, info, verify.

Exit codes: 0 ok, 1 samples failed or verification found problems, 2 bad input (recipe, folder),
3 storage error (disk full, unwritable output: free space and re-run to resume),
130 interrupted (re-run the same command to resume).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

from generator.dataset import lock
from generator.labels.polarization import PolarizationUnavailable
from generator.recipe import RecipeError, load_recipe

console = Console(stderr=True)


def work_rate(task) -> float | None:
    """Samples per second. `opacify run` sets the task fields `worked` (samples rendered or failed in
    this run; resumed ones cost nothing and would inflate the rate) and `work_start`; other commands
    use rich's own estimate."""
    if "worked" not in task.fields:
        return task.finished_speed or task.speed
    seconds = task.get_time() - task.fields["work_start"]
    return task.fields["worked"] / seconds if task.fields["worked"] and seconds > 0 else None


class RateColumn(ProgressColumn):
    """Samples per minute (work_rate)."""

    def render(self, task) -> Text:
        speed = work_rate(task)
        return Text(f"{speed * 60:.1f} samples/min" if speed else "-- samples/min", style="cyan")


class RemainingColumn(TimeRemainingColumn):
    """The ETA at work_rate: resumed samples do not make the end look closer."""

    def render(self, task) -> Text:
        if "worked" not in task.fields or task.total is None or task.finished:
            return super().render(task)
        rate = work_rate(task)
        if not rate:
            return Text("-:--:--", style="progress.remaining")
        minutes, seconds = divmod(int((task.total - task.completed) / rate), 60)
        hours, minutes = divmod(minutes, 60)
        return Text(f"{hours:d}:{minutes:02d}:{seconds:02d}", style="progress.remaining")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="opacify", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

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

    validate = sub.add_parser("validate", help="check a recipe without rendering")
    validate.add_argument("recipe", type=Path)
    validate.add_argument(
        "--dry-run", type=int, default=1, metavar="N", help="also sample the first N scene descriptions (no render)"
    )

    add = sub.add_parser("add", help="add modalities to an existing dataset from its stored scenes")
    add.add_argument("dir", type=Path)
    add.add_argument(
        "--outputs", nargs="+", required=True, metavar="OUTPUT", help="modalities to add: stokes, plane_distance"
    )

    ev = sub.add_parser("eval", help="score depth predictions against a dataset's ground truth")
    ev.add_argument("pred_dir", type=Path, help="one <key>.npy / .exr (metres) or .png (uint16 mm) per sample")
    ev.add_argument("dir", type=Path, help="Opacify dataset folder")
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

    info = sub.add_parser("info", help="summarize a dataset folder")
    info.add_argument("dir", type=_path_or_url, help="dataset folder or fsspec URL")
    info.add_argument("--json", action="store_true", help="print machine-readable JSON")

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

    export = sub.add_parser("export", help="write a dataset in another tool's layout (transcg, cleargrasp, ...)")
    export.add_argument("dir", type=Path, help="Opacify dataset folder")
    export.add_argument("--format", required=True, help="exporter name (generator.export.EXPORTERS)")
    export.add_argument("out", type=Path, help="output folder")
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

    view = sub.add_parser("view", help="contact sheet of a dataset (PNG)")
    view.add_argument("dir", type=Path)
    view.add_argument("--samples", type=int, default=16, help="rows (samples) in the sheet")
    view.add_argument("--tile-height", type=int, default=128, help="tile height in pixels")
    view.add_argument("--out", type=Path, required=True, help="PNG file to write")

    report = sub.add_parser("report", help="static self-contained HTML report of a dataset")
    report.add_argument("dir", type=Path)
    report.add_argument("--out", type=Path, required=True, help="HTML file to write")
    report.add_argument("--samples", type=int, default=64, help="samples shown in the contact sheets")
    return parser


def _path_or_url(text: str):
    """A local folder (Path), or an fsspec URL kept as a string (Path would fold its "//")."""
    from generator.dataset.target import Target, is_url

    if not is_url(text):
        return Path(text)
    try:
        Target(text)  # an unknown protocol, or its driver (s3fs, gcsfs, ...) not installed
    except (ImportError, ValueError) as err:
        raise argparse.ArgumentTypeError(f"{text}: {err}") from None
    return text


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        commands = {
            "run": cmd_run,
            "validate": cmd_validate,
            "add": cmd_add,
            "info": cmd_info,
            "verify": cmd_verify,
            "export": cmd_export,
            "view": cmd_view,
            "report": cmd_report,
            "eval": cmd_eval,
        }
        return commands[args.command](args)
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


def _load(args) -> Recipe:  # noqa: F821
    recipe = load_recipe(args.recipe)
    overrides = {k: getattr(args, k, None) for k in ("samples", "seed")}
    render = {"samples": getattr(args, "render_samples", None), "device": getattr(args, "device", None)}
    if getattr(args, "resolution", None):
        try:
            render["width"], render["height"] = (int(x) for x in args.resolution.lower().split("x"))
        except ValueError:
            raise RecipeError(
                "<command line>", [("--resolution", args.resolution, "WIDTHxHEIGHT, e.g. 640x480")]
            ) from None
    if any(v is not None for v in [*overrides.values(), *render.values()]):
        return recipe.with_overrides(render=render, **overrides)
    return recipe


def cmd_run(args) -> int:
    from generator.run.output import DatasetExistsError
    from generator.run.pipeline import run

    recipe = _load(args)
    if (args.shard is None) != (args.num_shards is None) or (
        args.num_shards is not None and not 0 <= args.shard < args.num_shards
    ):
        raise RecipeError(
            "<command line>",
            [("--shard/--num-shards", (args.shard, args.num_shards), "both together, with 0 <= shard < num_shards")],
        )
    if args.workers is not None and args.workers < 1:
        raise RecipeError("<command line>", [("--workers", args.workers, "an integer >= 1")])
    ray_flags = {
        "address": args.address,
        "num_cpus_per_worker": args.num_cpus_per_worker,
        "num_gpus_per_worker": args.num_gpus_per_worker,
    }
    if args.backend != "ray" and any(v is not None for v in ray_flags.values()):
        raise RecipeError("<command line>", [("--address/--num-*-per-worker", "", "only with --backend ray")])
    if args.recycle_after < 0:
        raise RecipeError("<command line>", [("--recycle-after", args.recycle_after, "an integer >= 0 (0 = never)")])
    if args.staging is not None and isinstance(args.out, Path):
        raise RecipeError("<command line>", [("--staging", str(args.staging), "only with an fsspec URL --out")])
    with _progress_bar("rendering") as bar:
        task = bar.add_task(f"rendering {recipe.name}", total=None)

        stop = _StopOnSigint(bar.console)
        worked = [0]  # samples rendered or failed in this run: the rate and ETA leave resumed ones out

        def on_event(event: dict) -> None:
            if args.progress == "jsonl":
                print(json.dumps(event), flush=True)
            stop.check()
            if event["event"] == "start":
                bar.update(task, total=event["planned"], completed=event["done"], worked=0, work_start=bar.get_time())
            elif event["event"] == "sample":
                worked[0] += not event.get("resumed")
                bar.update(task, advance=1, worked=worked[0])
                if event.get("failed"):
                    bar.console.print(f"[red]sample {event['key']} failed: {event['error']}[/red]")
            elif event["event"] == "workers_lost":
                bar.console.print(
                    f"[yellow]lost renderer worker(s) (exit codes {event['exitcodes']}); "
                    f"resubmitting {', '.join(event['resubmitting'])}"
                    + (f"; {', '.join(event['crashed_samples'])} used an attempt" if event["crashed_samples"] else "")
                    + "[/yellow]"
                )

        try:
            stop.install()
            summary = run(
                recipe,
                args.out,
                workers=args.workers or (0 if args.backend == "ray" else 1),
                shard=args.shard,
                num_shards=args.num_shards,
                overwrite=args.overwrite,
                progress=on_event,
                backend=args.backend,
                staging=args.staging,
                recycle_after=args.recycle_after,
                keep_failed=args.keep_failed,
                ray_options={k: v for k, v in ray_flags.items() if v is not None},
            )
        except (DatasetExistsError, lock.DatasetLocked) as err:
            console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
            return 2
        finally:
            stop.uninstall()
    console.print(
        f"[green]done[/green]: {summary.rendered} rendered, {summary.resumed} resumed, "
        f"{summary.failed} failed, {summary.shards} shards in {summary.seconds:.1f} s -> {summary.out}"
    )
    _print_info(args.out, console)  # stderr: stdout may carry --progress jsonl
    return 1 if summary.failures else 0


class _StopOnSigint:
    """Ctrl-C stops after the current sample; a second Ctrl-C stops at once.

    Blender runs Python callbacks during a render and swallows exceptions raised in them, so a
    KeyboardInterrupt raised there would be lost: the first SIGINT only sets a flag, checked between
    samples (in the progress callback, our own code)."""

    def __init__(self, out: Console):
        self.out, self.requested, self.previous = out, False, None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        self.out.print("[yellow]stopping after the current sample (Ctrl-C again to stop now)[/yellow]")

    def install(self) -> None:
        self.previous = signal.signal(signal.SIGINT, self._handler)

    def uninstall(self) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)

    def check(self) -> None:
        if self.requested:
            from generator.run.pipeline import StopRequested  # workers of a pool finish their current sample too

            raise StopRequested


def _progress_bar(description: str):
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        RateColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        RemainingColumn(),
    )
    return Progress(*columns, console=console, transient=False)


def _dataset_command(cmd):
    """A command reading (or extending) a dataset: what the data or the disk did wrong is one line,
    exit 2 for bad input (missing, malformed, damaged or hostile dataset), 3 for a storage error
    (disk full, read-only), never a traceback."""
    import functools

    @functools.wraps(cmd)
    def run_command(args) -> int:
        from generator.dataset.shards import CorruptShardError
        from generator.scene.assets import DatasetError

        try:
            return cmd(args)
        except (FileNotFoundError, FileExistsError, DatasetError, CorruptShardError) as err:
            console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
            return 2
        except OSError as err:  # dataset.StorageError names the path; a bare OSError its filename
            where = f" ({err.filename})" if getattr(err, "filename", None) and str(err.filename) not in str(err) else ""
            console.print(
                f"[red]storage error: {escape(str(err))}{escape(where)}[/red]", highlight=False, soft_wrap=True
            )
            return 3

    return run_command


@_dataset_command
def cmd_add(args) -> int:
    from generator.run.add import add_outputs

    with _progress_bar("adding") as bar:
        task = bar.add_task(f"adding {', '.join(args.outputs)}", total=None)

        def on_event(event: dict) -> None:
            if event["event"] == "start":
                bar.update(task, total=event["planned"], completed=0)
            else:
                bar.advance(task)

        manifest = add_outputs(args.dir, args.outputs, on_event)
    console.print(f"[green]done[/green]: {manifest['samples']} samples now have {', '.join(args.outputs)}")
    return 0


def cmd_eval(args) -> int:
    from generator.report.evaluate import evaluate
    from generator.report.metrics import format_table

    try:
        result = evaluate(args.pred_dir, args.dir, align=args.align, aggregate=args.aggregate)
    except (FileNotFoundError, ValueError) as err:
        console.print(f"[red]{err}[/red]")
        return 2
    regions = result["regions"] if args.region == "every" else {args.region: result["regions"].get(args.region, {})}
    Console().print(format_table(regions, title=f"depth metrics ({result['samples']} samples, {args.aggregate} mean)"))
    if result["missing"]:
        console.print(f"[yellow]{len(result['missing'])} samples had no prediction[/yellow]")
    out = args.json or args.pred_dir / "metrics.json"
    out.write_text(json.dumps(result, indent=1))
    console.print(f"metrics written to {out}")
    return 0


def cmd_validate(args) -> int:
    from generator.run.worker import check_inpainter, check_polarization
    from generator.scene.assets import NamingStore
    from generator.scene.sampling import describe, sample_scene

    recipe = _load(args)
    check_inpainter(recipe)  # the same checks as `run`
    store = NamingStore()
    for scene_index in range(min(args.dry_run, recipe.samples)):
        build = sample_scene(recipe, scene_index, store)
        describe(recipe, build, 0)
    variant = check_polarization(recipe)
    if variant:
        console.print(f"polarization: Mitsuba variant {variant}")
    console.print(
        f"[green]ok[/green]: {escape(str(args.recipe))} is a valid recipe "
        f"({recipe.samples} samples, {recipe.views_per_scene} views/scene, "
        f"{recipe.render.width}x{recipe.render.height}, outputs {', '.join(recipe.outputs)})"
    )
    return 0


def dataset_info(root) -> dict:
    from generator.dataset.manifest import read_manifest
    from generator.dataset.target import Target

    target = Target(root)
    manifest = read_manifest(target)
    sizes = {sub: target.tree_bytes(sub) for sub in ("shards", "meshes", "environments")}
    return {
        "dir": str(root),
        "name": manifest["recipe"]["name"],
        "samples": manifest["samples"],
        "planned_samples": manifest["planned_samples"],
        "complete": manifest["complete"],
        "shards": len(manifest["shards"]),
        "members": manifest["members"],
        "failures": len(manifest["failures"]),
        "bytes": sizes,
        "resolution": [manifest["recipe"]["render"]["width"], manifest["recipe"]["render"]["height"]],
        "seed": manifest["recipe"]["seed"],
        "versions": manifest["versions"],
        "writing": target.writer(manifest),
    }


def _print_info(root: Path, out: Console | None = None) -> None:
    info = dataset_info(root)
    table = Table(title=f"dataset {info['name']}  ({root})", show_header=False)
    state = "" if info["complete"] else " (incomplete: run again to resume)"
    if info["writing"] is not None:
        state = f" (being written by {lock.describe(info['writing'])})"
    table.add_row("samples", f"{info['samples']} of {info['planned_samples']} planned" + state)
    table.add_row("shards", f"{info['shards']}  ({info['bytes']['shards'] / 1e6:.1f} MB)")
    table.add_row("members / sample", ", ".join(info["members"]))
    table.add_row("resolution", "x".join(map(str, info["resolution"])))
    table.add_row("meshes", f"{info['bytes']['meshes'] / 1e6:.1f} MB")
    table.add_row("failures", str(info["failures"]))
    (out or Console()).print(table)


@_dataset_command
def cmd_info(args) -> int:
    info = dataset_info(args.dir)
    if args.json:
        print(json.dumps(info, indent=1))
    else:
        _print_info(args.dir)
    return 0


@_dataset_command
def cmd_verify(args) -> int:
    from generator.dataset.rebuild import rebuild_manifest
    from generator.dataset.target import Target
    from generator.dataset.verify import verify

    target = Target(args.dir)
    if args.rebuild_manifest:
        recipe = load_recipe(args.recipe) if args.recipe else None
        # it rewrites records and the manifest: not while a run or `add` writes the folder
        with target.writer_lock("opacify verify --rebuild-manifest"):
            manifest = rebuild_manifest(target, recipe)
        console.print(
            f"rebuilt {escape(str(args.dir))}/manifest.json from the shards: {len(manifest['shards'])} "
            f"shards, {manifest['samples']} of {manifest['planned_samples']} samples"
            + ("" if manifest["complete"] else " (incomplete: run again to render the rest)")
            + "".join(
                f"; damaged shard moved aside to {q} (a run renders its damaged samples again)"
                for q in manifest.get("quarantined", [])
            ),
            highlight=False,
        )
    problems = verify(target)
    for p in problems:
        console.print(f"[red]{escape(p)}[/red]", highlight=False, soft_wrap=True)
    if problems:
        console.print(f"[red]{len(problems)} problem(s) in {escape(str(args.dir))}[/red]")
        return 1
    console.print(f"[green]ok[/green]: every shard in {args.dir} matches its manifest")
    return 0


@_dataset_command
def cmd_export(args) -> int:
    from generator.export import EXPORTERS

    if args.format not in EXPORTERS:
        console.print(f"[red]unknown export format {args.format!r}; allowed: {', '.join(sorted(EXPORTERS))}[/red]")
        return 2
    with _progress_bar("exporting") as bar:
        task = bar.add_task(f"exporting {args.format}", total=None)

        def on_event(event: dict) -> None:
            if event["event"] == "start":
                bar.update(task, total=event["planned"], completed=0)
            elif event["event"] == "sample":
                bar.advance(task)

        try:
            summary = EXPORTERS[args.format](
                args.dir,
                args.out,
                progress=on_event,
                overwrite=args.overwrite,
                **_exporter_options(EXPORTERS[args.format], args),
            )
        except ValueError as err:  # an option out of range, a sample the format cannot take
            console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
            return 2
    console.print(
        f"[green]done[/green]: {args.format} export of {args.dir} -> {args.out} "
        f"({', '.join(f'{k} {v}' for k, v in summary.items() if k in ('samples', 'scenes', 'triplets'))})"
    )
    return 0


def _exporter_options(exporter, args) -> dict:
    """The format-specific options given on the command line that this exporter accepts."""
    import inspect

    opts = {k: getattr(args, k, None) for k in ("size", "margin", "prompt", "trigger", "seed")}
    if getattr(args, "mask_aug", None) is not None or getattr(args, "mask_aug_strength", None) is not None:
        import yaml

        from generator.train.mask_noise import MaskAugmentation

        data = yaml.safe_load(args.mask_aug.read_text()) if args.mask_aug else {}
        if args.mask_aug_strength is not None:
            data["strength"] = args.mask_aug_strength
        opts["augmentation"] = MaskAugmentation(**(data or {}))
    params = inspect.signature(exporter).parameters
    return {k: v for k, v in opts.items() if v is not None and k in params}


@_dataset_command
def cmd_view(args) -> int:
    from generator.dataset.manifest import read_manifest
    from generator.report.viewer import view

    total = read_manifest(args.dir)["samples"]
    with _progress_bar("viewing") as bar:
        task = bar.add_task("contact sheet", total=min(args.samples, total))
        sheet = view(
            args.dir, args.out, samples=args.samples, tile_height=args.tile_height, progress=lambda e: bar.advance(task)
        )
    console.print(f"[green]done[/green]: {args.out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0


@_dataset_command
def cmd_report(args) -> int:
    from generator.dataset.manifest import read_manifest
    from generator.report.html import report

    total = read_manifest(args.dir)["samples"]
    with _progress_bar("report") as bar:
        task = bar.add_task("statistics + contact sheets", total=total + min(args.samples, total))
        report(args.dir, args.out, max_samples=args.samples, progress=lambda e: bar.advance(task))
    console.print(f"[green]done[/green]: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
