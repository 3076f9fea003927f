"""One function per `opacify` subcommand (`cmd_run`, `cmd_add`, ...), and the dataset summary they print."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from generator.cli.console import StopOnSigint, console, progress_bar, training_bar
from generator.dataset import lock
from generator.recipe import Recipe, RecipeError, load_recipe


def _wxh(text: str) -> tuple[int, int] | None:
    """ "640x480" -> (640, 480); None when the text is not two integers joined by x."""
    try:
        width, height = (int(x) for x in text.lower().split("x"))
    except ValueError:
        return None
    return width, height


def _load(args) -> Recipe:
    recipe = load_recipe(args.recipe)
    overrides = {k: getattr(args, k, None) for k in ("samples", "seed")}
    render = {"samples": getattr(args, "render_samples", None), "device": getattr(args, "device", None)}
    if getattr(args, "resolution", None):
        size = _wxh(args.resolution)
        if size is None:
            raise RecipeError("<command line>", [("--resolution", args.resolution, "WIDTHxHEIGHT, e.g. 640x480")])
        render["width"], render["height"] = size
    if any(v is not None for v in [*overrides.values(), *render.values()]):
        return recipe.with_overrides(render=render, **overrides)
    return recipe


def cmd_run(args) -> int:
    from generator.run.output import DatasetExistsError
    from generator.run.pipeline import ManagerLost, run
    from generator.storage import DatasetError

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
    with progress_bar("rendering") as bar:
        task = bar.add_task(f"rendering {recipe.name}", total=None)

        stop = StopOnSigint(bar.console)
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
            elif event["event"] == "earlier_crash":
                bar.console.print(
                    f"[yellow]the last run's process crashed while rendering {', '.join(event['keys'])} "
                    f"(see .opacify/staging/*/*.crashes.json): one attempt used; after {event['attempts']} such "
                    "crashes a sample is recorded as failed and the run goes on (--workers 2 survives a crash "
                    "within one run)[/yellow]",
                    highlight=False,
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
        except (DatasetExistsError, lock.DatasetLocked, DatasetError) as err:  # DatasetError: damaged state files
            console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
            return 2
        except ManagerLost as err:
            console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
            return 1
        finally:
            stop.uninstall()
    console.print(
        f"[green]done[/green]: {summary.rendered} rendered, {summary.resumed} resumed, "
        f"{summary.failed} failed, {summary.shards} shards in {summary.seconds:.1f} s -> {summary.out}"
    )
    _print_info(args.out, console)  # stderr: stdout may carry --progress jsonl
    return 1 if summary.failures else 0


def _dataset_command(cmd):
    """A command reading (or extending) a dataset: what the data or the disk did wrong is one line,
    exit 2 for bad input (missing, malformed, damaged or hostile dataset), 3 for a storage error
    (disk full, read-only), never a traceback."""
    import functools

    @functools.wraps(cmd)
    def run_command(args) -> int:
        from generator.dataset.shards import CorruptShardError
        from generator.storage import DatasetError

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

    if getattr(args, "staging", None) is not None and isinstance(args.dir, Path):
        raise RecipeError("<command line>", [("--staging", str(args.staging), "only with an fsspec URL DIR")])
    with progress_bar("adding") as bar:
        task = bar.add_task(f"adding {', '.join(args.outputs)}", total=None)

        def on_event(event: dict) -> None:
            if event["event"] == "start":
                bar.update(task, total=event["planned"], completed=0)
            else:
                bar.advance(task)

        manifest = add_outputs(args.dir, args.outputs, on_event, staging=getattr(args, "staging", None))
    console.print(f"[green]done[/green]: {manifest['samples']} samples now have {', '.join(args.outputs)}")
    return 0


@_dataset_command
def cmd_eval(args) -> int:
    from generator.report.evaluate import evaluate
    from generator.report.metrics import format_table

    try:
        result = evaluate(args.pred_dir, args.dir, align=args.align, aggregate=args.aggregate)
    except ValueError as err:  # a prediction that does not decode or fit (a damaged dataset: _dataset_command)
        console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
        return 2
    regions = result["regions"] if args.region == "every" else {args.region: result["regions"].get(args.region, {})}
    Console().print(format_table(regions, title=f"depth metrics ({result['samples']} samples, {args.aggregate} mean)"))
    if result["missing"]:
        console.print(f"[yellow]{len(result['missing'])} samples had no prediction[/yellow]")
    out = args.json or args.pred_dir / "metrics.json"
    out.write_text(json.dumps(result, indent=1))
    console.print(f"metrics written to {out}")
    return 0


def _benchmark_config(args):
    from generator.benchmark.config import BenchmarkConfig, TrainConfig

    weights = []
    if args.lr <= 0 or args.tr_weight < 0:
        weights.append(("--lr/--tr-weight", (args.lr, args.tr_weight), "lr > 0, tr-weight >= 0"))
    size = _training_flags(args, weights)
    train = TrainConfig(
        steps=args.steps,
        batch=args.batch,
        lr=args.lr,
        width=args.width,
        tr_weight=args.tr_weight,
        seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        architecture=args.architecture,
        augment=not args.no_augment,
        val_frames=args.val_frames,
    )
    return BenchmarkConfig(size=size, device=args.device, split=args.split, limit=args.limit, train=train)


def _segmentation_config(args):
    from generator.benchmark.config import MaskTrainConfig, SegmentationConfig

    weights = []
    if args.lr <= 0 or args.dice_weight < 0:
        weights.append(("--lr/--dice-weight", (args.lr, args.dice_weight), "lr > 0, dice-weight >= 0"))
    size = _training_flags(args, weights)
    train = MaskTrainConfig(
        steps=args.steps,
        batch=args.batch,
        lr=args.lr,
        width=args.width,
        dice_weight=args.dice_weight,
        seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        augment=not args.no_augment,
        val_frames=args.val_frames,
    )
    return SegmentationConfig(size=size, device=args.device, split=args.split, limit=args.limit, train=train)


def _training_flags(args, weights: list) -> tuple[int, int]:
    """The model size of a benchmark's flags, checked with the other flags both benchmarks share
    (``weights``: the problems of its own loss weights); RecipeError listing every problem."""
    problems = []
    size = _wxh(args.size)
    if size is None or min(size) < 16:
        problems.append(("--size", args.size, "WIDTHxHEIGHT, each >= 16, e.g. 320x180"))
    for flag, value, low in (
        ("--steps", args.steps, 1),
        ("--batch", args.batch, 1),
        ("--width", args.width, 1),
        ("--checkpoint-every", args.checkpoint_every, 1),
        ("--limit", args.limit or 1, 1),
        ("--val-frames", args.val_frames, 0),
    ):
        if value < low:
            problems.append((flag, value, f"an integer >= {low}"))
    problems += weights
    if sum(a is not None for a in (args.train, args.compare, args.model)) != 1:
        problems.append(
            (
                "--train/--compare/--model",
                "",
                "exactly one: --train DATASET, --compare DATASET_A DATASET_B ... or --model MODEL_PT ...",
            )
        )
    if args.compare is not None and len(args.compare) < 2:
        problems.append(("--compare", [str(p) for p in args.compare], "two or more datasets"))
    if problems:
        raise RecipeError("<command line>", problems)
    return size


def cmd_benchmark(args) -> int:
    from generator.benchmark.frames import BenchmarkInputError

    if args.benchmark == "segmentation":
        from generator.benchmark.segmentation import evaluate_mask_models as evaluate_models
        from generator.benchmark.segmentation import run_segmentation as run_benchmark

        config, table = _segmentation_config(args), segmentation_table
    else:
        from generator.benchmark.depth_completion import evaluate_models, run_benchmark

        config, table = _benchmark_config(args), benchmark_table
    datasets = [args.train] if args.train is not None else list(args.compare or [])
    try:
        with training_bar() as bar:
            tasks = {}

            def on_event(event: dict) -> None:
                if event["event"] == "stage":
                    console.print(escape(event["text"]), highlight=False)
                elif event["event"] == "train":
                    tasks[event["name"]] = bar.add_task(f"training on {event['name']}", total=event["steps"])
                elif event["event"] == "step":
                    bar.update(
                        tasks[event["name"]],
                        completed=event["step"],
                        description=f"training on {event['name']} loss {event['loss']:.4f}",
                    )

            if args.model:
                summary = evaluate_models(
                    args.model, args.real, args.out, config, overwrite=args.overwrite, on_event=on_event
                )
            else:
                command = "opacify " + " ".join(shlex.quote(a) for a in args.argv)
                summary = run_benchmark(
                    datasets, args.real, args.out, config, overwrite=args.overwrite, on_event=on_event, command=command
                )
    except (BenchmarkInputError, FileExistsError) as err:
        console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
        return 2
    Console().print(table(summary))
    console.print(f"report written to {summary['report']}")
    return 0


def cmd_complete(args) -> int:
    from generator.benchmark.complete import complete_folder
    from generator.benchmark.depth_completion import require_torch
    from generator.benchmark.frames import BenchmarkInputError

    try:
        require_torch()
        with progress_bar("completing depth") as bar:
            task = None
            for done, total, _ in complete_folder(
                args.model, args.in_dir, args.out_dir, fmt=args.format, device=args.device, overwrite=args.overwrite
            ):
                if task is None:
                    task = bar.add_task("completing depth", total=total)
                bar.update(task, completed=done)
    except (BenchmarkInputError, FileExistsError) as err:
        console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
        return 2
    console.print(f"completed depth written to {escape(str(args.out_dir))} (completion.json lists every frame)")
    return 0


def segmentation_table(summary: dict) -> Table:
    """IoU / precision / recall / boundary F per method, mean over the real frames."""
    from generator.benchmark.figures import MASK_METRICS, mask_rows

    real = summary["real"]
    table = Table(title=f"glass segmentation on {real['frames']} real frames ({real['layout']}), mean over frames")
    for col in ("method", *(f"{t} ({summary['boundary_px']} px)" if m == "boundary_f" else t for m, t in MASK_METRICS)):
        table.add_column(col, justify="left" if col == "method" else "right")
    for method, frame, cells in mask_rows(summary["results"]):
        if frame == "mean":
            table.add_row(method, *cells)
    return table


def benchmark_table(summary: dict) -> Table:
    """RMSE / REL / MAE / δ per method on Ω_tr, Ω_obj (where known) and the whole image."""
    from generator.benchmark.scoring import relative_gain
    from generator.report.metrics import THRESHOLDS

    real = summary["real"]
    table = Table(title=f"depth completion on {real['frames']} real frames ({real['layout']}), mean over images")
    for col in (
        "method",
        "region",
        "RMSE m",
        "REL",
        "MAE m",
        *(f"δ<{t:.2f} %" for t in THRESHOLDS),
        "vs raw",
        "vs filled",
    ):
        table.add_column(col, justify="left" if col in ("method", "region") else "right")
    raw, filled = summary["results"]["raw"], summary["results"]["filled"]
    for method, result in summary["results"].items():
        for region, m in result.items():
            gain = "" if method == "raw" else f"{-100 * relative_gain(raw, result, region):+.1f} %"
            vs_filled = "" if method in ("raw", "filled") else f"{-100 * relative_gain(filled, result, region):+.1f} %"
            table.add_row(
                method if region == next(iter(result)) else "",
                {"tr": "Ω_tr", "obj": "Ω_obj", "all": "all"}[region],
                f"{m['rmse']:.4f}",
                f"{m['rel']:.4f}",
                f"{m['mae']:.4f}",
                *(f"{100 * m[f'delta_{t:.2f}']:.1f}" for t in THRESHOLDS),
                gain,
                vs_filled,
                end_section=region == list(result)[-1],
            )
    return table


def cmd_validate(args) -> int:
    from generator.run.worker import check_environments, check_inpainter, check_polarization, check_tone
    from generator.scene.assets import NamingStore
    from generator.scene.sampling import describe, sample_scene

    recipe = _load(args)
    check_inpainter(recipe)  # the same checks as `run`
    check_environments(recipe)
    check_tone(recipe)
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
            )
            + (
                f"; no digest survived for {', '.join(manifest['rederived'])}: their meta.json (K, pose, seeds)"
                " was checked against the recipe instead"
                if manifest.get("rederived")
                else ""
            ),
            highlight=False,
        )
    problems = verify(target)
    for p in problems:
        console.print(f"[red]{escape(p)}[/red]", highlight=False, soft_wrap=True)
    return _verdict(args.dir, len(problems), "problem(s)", f"every shard in {args.dir} matches its manifest")


def _verdict(where, found: int, what: str, healthy: str) -> int:
    """The last line of `verify` and `doctor`: how many findings (exit 1), or the healthy line (exit 0)."""
    if found:
        console.print(f"[red]{found} {what} in {escape(str(where))}[/red]")
        return 1
    console.print(f"[green]ok[/green]: {escape(healthy)}", highlight=False)
    return 0


@_dataset_command
def cmd_doctor(args) -> int:
    from generator.dataset.doctor import diagnose

    findings = diagnose(args.dir)
    for f in findings:
        console.print(f"[red]problem[/red]: {escape(f.problem)}", highlight=False, soft_wrap=True)
        console.print(f"  [green]repair[/green]: {escape(f.repair)}", highlight=False, soft_wrap=True)
    healthy = f"{args.dir} is healthy: complete, every shard matches its manifest"
    return _verdict(args.dir, len(findings), "finding(s)", healthy)


SUMMARY_COUNTS = ("samples", "scenes", "triplets", "images", "annotations")  # what `export` says it wrote


@_dataset_command
def cmd_export(args) -> int:
    from generator.export import EXPORTERS

    if args.format not in EXPORTERS:
        console.print(f"[red]unknown export format {args.format!r}; allowed: {', '.join(sorted(EXPORTERS))}[/red]")
        return 2
    with progress_bar("exporting") as bar:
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
    counts = ", ".join(f"{k} {v}" for k, v in summary.items() if k in SUMMARY_COUNTS)
    console.print(f"[green]done[/green]: {args.format} export of {args.dir} -> {args.out} ({counts})")
    for warning in summary.get("warnings", []):
        console.print(f"[yellow]warning[/yellow]: {escape(warning)}", highlight=False, soft_wrap=True)
    return 0


def _exporter_options(exporter, args) -> dict:
    """The format-specific options given on the command line that this exporter accepts."""
    import inspect

    opts = {
        k: getattr(args, k, None) for k in ("size", "margin", "prompt", "trigger", "seed", "images", "min_visible_px")
    }
    if getattr(args, "categories", None) is not None:
        import yaml

        try:
            opts["category_map"] = yaml.safe_load(args.categories.read_text())
        except (OSError, yaml.YAMLError) as err:
            raise ValueError(f"--categories {args.categories}: {' '.join(str(err).split())[:160]}") from None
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
    with progress_bar("viewing") as bar:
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
    from generator.report.image_stats import format_checks

    total = read_manifest(args.dir)["samples"]
    with progress_bar("report") as bar:
        task = bar.add_task("statistics + contact sheets", total=total + min(args.samples, total))
        stats = report(args.dir, args.out, max_samples=args.samples, progress=lambda e: bar.advance(task))
    console.print(f"[green]done[/green]: {args.out}")
    for line in format_checks(stats["image_checks"]):  # the image targets (image_stats.THRESHOLDS), as in the report
        console.print(f"  {line}", markup=False, highlight=False, soft_wrap=True)
    return 0


def cmd_assets(args) -> int:
    """`opacify assets list|check|fetch` (generator.catalog, docs/assets.md)."""
    return {"list": _assets_list, "check": _assets_check, "fetch": _assets_fetch}[args.assets](args)


def _assets_list(args) -> int:
    from generator.catalog.listing import CatalogError, catalog

    try:
        data = catalog(load_recipe(args.recipe) if args.recipe else None)
    except CatalogError as err:
        console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
        return 2
    if args.json:
        print(json.dumps(data, indent=1))
        return 0
    out = Console()
    families = Table(title="material families (assets/materials.yaml)")
    for column in ("family", "covers", "description"):
        families.add_column(column)
    for name, entry in data["material_families"].items():
        families.add_row(name, ", ".join(entry["covers"]), entry["description"])
    out.print(families)
    kinds = Table(show_header=False, title="built-in objects and environments")
    for label, key in (
        ("vessel kinds", "vessel_kinds"),
        ("decorations", "decorations"),
        ("distractor shapes", "distractor_shapes"),
        ("container kinds", "container_kinds"),
        ("bpy studio-light HDRIs", "blender_hdris"),
    ):
        names = [Path(n).stem for n in data[key]] if key == "blender_hdris" else data[key]
        kinds.add_row(label, ", ".join(names) or "(bpy not installed)")
    kinds.add_row("procedural skies", "gradient sky, sun, softboxes (environment.procedural_weight)")
    out.print(kinds)
    if "recipe_folders" in data:
        folders = Table(title=f"folders of {args.recipe}")
        for column in ("field", "kind", "path", "usable"):
            folders.add_column(column)
        for entry in data["recipe_folders"]:
            folders.add_row(entry["field"], entry["kind"], entry["path"], str(entry["count"]))
        out.print(folders if data["recipe_folders"] else f"{args.recipe}: no user folders")
    return 0


def _folder_summary(folder: Path, problems: list) -> dict:
    from generator.catalog.check import scan
    from generator.scene.set.pbr import find_sets

    found = scan(folder) if folder.is_dir() else None
    return {
        "folder": str(folder),
        "meshes": len(found.meshes) if found else 0,
        "hdris": len(found.hdris) if found else 0,
        "pbr_sets": len(find_sets(folder)[0]) if found and found.pbr_maps else 0,
        "problems": [p.as_dict() for p in problems],
    }


def _assets_check(args) -> int:
    from generator.catalog.check import check

    styles = {"error": "red", "warning": "yellow", "info": "cyan"}
    failing = {"error", "warning"} if args.strict else {"error"}
    reports, failed = [], False
    for folder in args.folders:
        problems = check(folder)
        reports.append(_folder_summary(folder, problems))
        failed |= any(p.severity in failing for p in problems)
        if args.json:
            continue
        for p in problems:  # one line each, never wrapped, never read as markup
            console.print(f"{p.severity}: {p}", style=styles[p.severity], markup=False, highlight=False, soft_wrap=True)
        r = reports[-1]
        counts = {s: sum(p.severity == s for p in problems) for s in styles}
        console.print(
            f"{folder}: meshes: {r['meshes']}, HDRIs: {r['hdris']}, complete PBR sets: {r['pbr_sets']}; "
            f"errors: {counts['error']}, warnings: {counts['warning']}",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )
    if args.json:
        print(json.dumps({"folders": reports}, indent=1))
    return 1 if failed else 0


def _assets_fetch(args) -> int:
    """Exit 2: the request cannot be honoured (unknown id, resolution, format, bad --out); 4: the
    network, the server or the transfer failed (partial downloads are kept for a re-run); 3: a storage
    error writing OUT; 130: Ctrl-C."""
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TransferSpeedColumn

    from generator.catalog import fetch, sources, transfer

    kind = args.type or ("hdris" if args.source == "polyhaven" else "textures")
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), DownloadColumn(), TransferSpeedColumn())
    try:
        assets = sources.plan(
            args.source,
            kind,
            args.ids,
            args.query,
            args.limit,
            args.resolution,
            args.format,
            args.api_url,
            args.timeout,
        )
        with Progress(*columns, console=console) as bar:
            task = bar.add_task(f"{args.source}: {len(assets)} assets", total=_total_bytes(assets))
            streamed = [0]

            def on_bytes(n: int) -> None:
                streamed[0] += n
                bar.advance(task, n)

            def on_done(result) -> None:  # resumed and skipped bytes count too, so the bar ends full
                bar.advance(task, max(0, _total_bytes([result.asset]) - streamed[0]))
                streamed[0] = 0
                word = "fetched" if result.status == "fetched" else "already complete"
                bar.console.print(f"{word}: {result.path}", markup=False, highlight=False, soft_wrap=True)

            results = fetch.fetch(assets, args.out, args.timeout, on_done=on_done, on_bytes=on_bytes)
    except transfer.AssetRequestError as err:
        console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
        return 2
    except transfer.FetchError as err:
        console.print(f"[red]{escape(str(err))}[/red]", highlight=False, soft_wrap=True)
        return 4
    except OSError as err:  # disk full, read-only or unwritable --out: names the path
        where = f" ({err.filename})" if getattr(err, "filename", None) and str(err.filename) not in str(err) else ""
        console.print(f"[red]storage error: {escape(str(err))}{escape(where)}[/red]", highlight=False, soft_wrap=True)
        return 3
    except KeyboardInterrupt:
        where = fetch.staging_dir(args.out)
        console.print(f"[yellow]interrupted: partial downloads are kept in {escape(str(where))}; re-run to resume")
        return 130
    field = "environment.folders" if kind == "hdris" else "surfaces.pbr_folders"
    new = sum(r.status == "fetched" for r in results)
    console.print(
        f"[green]done[/green]: {new} fetched, {len(results) - new} already complete in {escape(str(args.out))} "
        f"(name it in a recipe's {field})",
        highlight=False,
        soft_wrap=True,
    )
    return 0


def _total_bytes(assets) -> int | None:
    sizes = [f.size for a in assets for f in a.files]
    return sum(sizes) if sizes and None not in sizes else None
