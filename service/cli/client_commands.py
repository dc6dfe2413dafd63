"""``fishdreamer complete IMAGE`` (in-process, HTTP or gRPC) and ``fishdreamer batch DIR`` (gRPC or Ray engine)."""

from __future__ import annotations

import argparse
import asyncio
import csv
import json
import os
import stat
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from model.runtime import RUNTIMES
from service.cli import CommandError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".bmp", ".tif", ".tiff")
SUFFIX_NAMES = tuple(suffix[1:] for suffix in IMAGE_SUFFIXES)  # pyarrow's FileInfo.extension has no dot
OUTPUT_SUFFIXES = {
    "completed_image_png": "_completed.png",
    "label_png": "_label.png",
    "label_color_png": "_label_color.png",
    "confidence_png": "_confidence.png",
    "source_png": "_source.png",
}
RETRYABLE = ("UNAVAILABLE", "RESOURCE_EXHAUSTED")
FALLBACK_NOTE = (
    "no fisheye border was found (fov_source fallback): the inscribed circle was assumed and everything outside it "
    "painted over; give --cx/--cy/--r, or --require-fov to refuse such frames"
)


def register(subparsers: argparse._SubParsersAction) -> None:
    complete = subparsers.add_parser(
        "complete",
        help="complete one image; outputs are written beside it",
        description="Complete IMAGE in-process (default), or through a running server with --grpc/--url. "
        "Writes IMAGE_completed.png, IMAGE_label.png, IMAGE_label_color.png and IMAGE_metrics.json.",
    )
    complete.add_argument("image", type=Path, help="the fisheye image")
    where = complete.add_mutually_exclusive_group()
    where.add_argument("--grpc", metavar="ADDR", help="a server's gRPC address, e.g. 127.0.0.1:50051")
    where.add_argument("--url", help="a server's HTTP URL, e.g. http://127.0.0.1:8000")
    _add_frame_options(complete)
    complete.add_argument("--out-dir", type=Path, help="write outputs here instead of beside the image")
    complete.add_argument("--weights", help="in-process only: weights directory (default: embedded)")
    complete.add_argument("--runtime", choices=RUNTIMES, help="in-process only (default auto)")
    complete.add_argument("--device", choices=("auto", "cpu", "cuda"), help="in-process only")
    complete.add_argument("--precision", choices=("fp32", "bf16", "fp16"), help="in-process only")
    complete.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for a server (default 60)")
    _add_message_limit(complete, "--grpc only: ")
    _add_access_options(complete)
    complete.set_defaults(handler=run_complete)

    batch = subparsers.add_parser(
        "batch",
        help="complete a folder of images: through a server's CompleteStream, or on a Ray cluster",
        description="Say where frames are completed: --grpc ADDR (a running server) or --engine ray. "
        "--engine grpc (the default when --grpc is given): send every image of DIR over one gRPC "
        "CompleteStream with a bounded number of frames in flight, retrying UNAVAILABLE / RESOURCE_EXHAUSTED "
        "with backoff. --engine ray: run the service's stages as a Ray Data job, the model loaded once per "
        "actor; DIR (or a .txt list of frames) may then also name URIs Ray Data reads (s3://bucket/frames/). "
        "Both write per-frame outputs and metrics.csv into --out, skip frames whose outputs are already there "
        "(resume), and list bad frames with their error instead of stopping.",
    )
    batch.add_argument(
        "directory",
        metavar="DIR",
        help="folder of images, or a .txt list of image paths, one per "
        "line (--engine ray: also a URI prefix, or URIs in the list)",
    )
    batch.add_argument(
        "--engine",
        choices=("grpc", "ray"),
        help="where frames are completed: grpc (implied by --grpc) or ray (a Ray cluster, or a local Ray "
        "started on this machine without --ray-address); one of them must be given",
    )
    batch.add_argument("--out", type=Path, help="output folder (default DIR/completed; not DIR itself)")
    batch.add_argument("--overwrite", action="store_true", help="complete every frame again, even those done")
    grpc_engine = batch.add_argument_group("--engine grpc")
    grpc_engine.add_argument("--grpc", metavar="ADDR", help="the server's gRPC address")
    grpc_engine.add_argument("--max-in-flight", type=int, default=8, help="frames sent but not answered (default 8)")
    grpc_engine.add_argument("--retries", type=int, default=6, help="retries per frame before giving up (default 6)")
    grpc_engine.add_argument("--backoff", type=float, default=0.25, help="first retry delay in seconds (doubles)")
    grpc_engine.add_argument(
        "--connect-timeout",
        type=float,
        default=10.0,
        help="seconds to wait for the server to accept the connection before giving up (default 10)",
    )
    _add_message_limit(grpc_engine)
    # batch streams over gRPC only; --url (complete's HTTP option) gets a one-line pointer, not argparse's "unknown"
    batch.add_argument("--url", help=argparse.SUPPRESS)
    ray_engine = batch.add_argument_group("--engine ray")
    ray_engine.add_argument(
        "--ray-address",
        metavar="ADDR",
        help="an existing cluster: its head's HOST:6379, or "
        "auto on a cluster node (default: start a local Ray on this machine)",
    )
    ray_engine.add_argument("--replicas", type=int, default=1, help="actors, each with its own model (default 1)")
    ray_engine.add_argument("--batch-size", type=int, default=2, help="frames per model batch (default 2; 8 on a GPU)")
    ray_engine.add_argument("--cpus-per-replica", type=float, default=1.0, help="CPUs each actor reserves (default 1)")
    ray_engine.add_argument("--gpus-per-replica", type=float, default=0.0, help="GPUs each actor reserves (default 0)")
    ray_engine.add_argument("--weights", help="weights directory every worker can read (default: embedded)")
    ray_engine.add_argument("--runtime", choices=RUNTIMES)
    ray_engine.add_argument("--device", choices=("auto", "cpu", "cuda"))
    ray_engine.add_argument("--precision", choices=("fp32", "bf16", "fp16"))
    ray_engine.add_argument("--torch-threads", type=int, help="inference threads per actor (default: library's)")
    _add_frame_options(batch)
    _add_access_options(batch, tls_help="TLS for --grpc: the server certificate or its CA to trust")
    batch.set_defaults(handler=run_batch)


def _add_message_limit(parser: argparse._ActionsContainer, prefix: str = "") -> None:
    parser.add_argument(
        "--max-message-bytes",
        type=int,
        default=32 * 1024 * 1024,
        metavar="BYTES",
        help=f"{prefix}the server's --max-body-bytes (default 32 MiB, its default): a frame over it fails alone, "
        "before it is sent, instead of ending the gRPC call",
    )


def _max_message_bytes(args: argparse.Namespace) -> int:
    if args.max_message_bytes < 1:
        raise CommandError("--max-message-bytes must be at least 1")
    return args.max_message_bytes


def _add_access_options(
    parser: argparse.ArgumentParser,
    tls_help: str = "TLS (gRPC, or HTTPS with an https:// --url): the server certificate or its CA to trust",
) -> None:
    parser.add_argument(
        "--api-key",
        default=os.environ.get("FISHDREAMER_API_KEY") or None,
        help="the server's API key (default: $FISHDREAMER_API_KEY; none = no auth)",
    )
    parser.add_argument(
        "--tls-ca",
        type=Path,
        metavar="PEM",
        help=tls_help,
    )


@dataclass(frozen=True)
class Access:
    """How a client reaches a server that may want a key and TLS."""

    api_key: str | None = None
    tls_ca: Path | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Access:
        tls_ca = getattr(args, "tls_ca", None)
        if tls_ca is not None and not tls_ca.is_file():
            raise CommandError(f"--tls-ca {tls_ca} is not a file; pass the server's PEM certificate")
        if tls_ca is not None:
            import ssl

            try:
                ssl.create_default_context(cafile=str(tls_ca))
            except ssl.SSLError as exc:
                raise CommandError(
                    f"--tls-ca {tls_ca} is not a PEM certificate ({exc.reason}); pass the "
                    "server's certificate or its CA in PEM form"
                ) from None
        return cls(getattr(args, "api_key", None), tls_ca)

    def client_kw(self) -> dict[str, Any]:
        """The fishdreamer-client keywords: the key and the certificate to trust."""
        return {"api_key": self.api_key, "tls_ca": self.tls_ca}


def _add_frame_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cx", type=float, help="FoV circle centre x (px); with --cy and --r")
    parser.add_argument("--cy", type=float, help="FoV circle centre y (px)")
    parser.add_argument("--r", type=float, help="FoV circle radius (px)")
    parser.add_argument("--include-confidence", action="store_true", help="also write the confidence map")
    parser.add_argument(
        "--include-source",
        action="store_true",
        help="also write the source map: per pixel 0 observed, 1 painted by the model, 2 by the classical fill",
    )
    parser.add_argument(
        "--require-fov",
        action="store_true",
        help="refuse a frame with no fisheye border (a plain photo) instead of assuming the inscribed circle",
    )


def _fov_from_args(args: argparse.Namespace) -> tuple[float, float, float] | None:
    given = [v for v in (args.cx, args.cy, args.r) if v is not None]
    if not given:
        return None
    if len(given) != 3:
        raise CommandError("give the FoV circle as all of --cx, --cy and --r, or none of them")
    return (args.cx, args.cy, args.r)


def write_outputs(image_path: Path, out_dir: Path, files: dict[str, bytes], metrics: dict[str, Any]) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for key, suffix in OUTPUT_SUFFIXES.items():
        if files.get(key):
            target = out_dir / f"{image_path.stem}{suffix}"
            target.write_bytes(files[key])
            written.append(target)
    target = out_dir / f"{image_path.stem}_metrics.json"
    partial = target.with_suffix(".json.partial")  # written last and renamed: its presence means "frame done"
    partial.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    partial.replace(target)
    written.append(target)
    return written


def writable_folder(folder: Path, what: str) -> None:
    """Check ``folder`` can be created (if need be) and written to: a one-line error, before any work. What it
    creates for the check it removes again, so a run that fails later leaves no empty folder behind."""
    created = [p for p in (folder, *folder.parents) if not p.exists() and not p.is_symlink()]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".fishdreamer-write-check-"):
            pass
        for path in created:  # deepest first
            path.rmdir()
    except FileExistsError:
        raise CommandError(f"{what}: a file of that name is in the way; give a folder") from None
    except NotADirectoryError:
        raise CommandError(f"{what}: part of that path is a file, not a folder; give a folder") from None
    except OSError as exc:
        raise CommandError(f"{what}: cannot write there ({exc.strerror or exc}); give a writable folder") from None


# --- complete ------------------------------------------------------------------------------------
def run_complete(args: argparse.Namespace) -> int:
    if not args.image.is_file():
        raise CommandError(f"{args.image} is not a file")
    out_dir = args.out_dir or args.image.parent
    where = f"--out-dir {out_dir}" if args.out_dir else f"{out_dir} (beside the image; give --out-dir)"
    writable_folder(out_dir, where)
    image = args.image.read_bytes()
    fov = _fov_from_args(args)
    access = Access.from_args(args)
    if args.grpc or args.url:
        files, metrics = _complete_remote(args, image, fov, access)
    else:
        files, metrics = _complete_in_process(args, image, fov)
    written = write_outputs(args.image, out_dir, files, metrics)
    frame_metrics = metrics.get("metrics", {})
    timings = frame_metrics.get("timings_ms", {})
    source = frame_metrics.get("fov_source", "")
    print(
        f"{args.image}: {metrics.get('width')}×{metrics.get('height')} px, {timings.get('total', 0):.0f} ms, "
        f"FoV circle {source or 'unknown'}"
    )
    if source == "fallback":
        print(f"  note: {FALLBACK_NOTE}")
    for path in written:
        print(f"  wrote {path}")
    return 0


def _complete_in_process(
    args: argparse.Namespace, image: bytes, fov: tuple[float, float, float] | None
) -> tuple[dict[str, bytes], dict[str, Any]]:
    from service.core.pipeline import CompletionRequest, OutputOptions, checked_fov_circle, complete_now
    from service.core.serving import load_predictor
    from service.core.settings import ServiceSettings

    overrides = {k: getattr(args, k) for k in ("weights", "runtime", "device", "precision") if getattr(args, k)}
    settings = ServiceSettings(**overrides)
    predictor = load_predictor(settings)
    request = CompletionRequest(
        image=image,
        fov_circle=checked_fov_circle(*fov) if fov else None,
        outputs=OutputOptions(include_confidence=args.include_confidence, include_source=args.include_source),
        require_fov=args.require_fov,
    )
    result = complete_now(predictor, request, settings.max_pixels)
    files = {k: getattr(result.outputs, k) for k in OUTPUT_SUFFIXES}
    summary = {
        "request_id": result.request_id,
        "width": result.width,
        "height": result.height,
        "fov_circle": {"cx": result.fov_circle.cx, "cy": result.fov_circle.cy, "r": result.fov_circle.r},
        "metrics": result.metrics.model_dump(mode="json"),
    }
    return {k: v for k, v in files.items() if v}, summary


def _complete_remote(
    args: argparse.Namespace, image: bytes, fov: tuple[float, float, float] | None, access: Access
) -> tuple[dict[str, bytes], dict[str, Any]]:
    """One frame through a running server with fishdreamer-client (HTTP for --url, gRPC for --grpc)."""
    from fishdreamer_client import FishDreamerError, GrpcClient, HttpClient, UnavailableError
    from fishdreamer_client.errors import UNREACHABLE

    target = args.grpc or args.url
    if args.grpc:
        limit = _max_message_bytes(args)
        client = GrpcClient(target, timeout=args.timeout, max_message_bytes=limit, **access.client_kw())
    else:
        client = None
    client = client or HttpClient(target, timeout=args.timeout, **access.client_kw())
    options = {"fov_circle": fov, "include_confidence": args.include_confidence, "include_source": args.include_source}
    if args.require_fov:
        options["require_fov"] = True
    try:
        with client:
            completion = client.complete(image, **options)
    except UnavailableError as exc:
        if exc.code != UNREACHABLE:
            raise CommandError(f"{target} answered {exc.status}: {exc}") from None
        raise CommandError(f"cannot reach {target}: {exc.message}") from None
    except FishDreamerError as exc:
        raise CommandError(f"{target} answered {exc.status}: {exc}") from None
    return completion.files(), dict(completion.wire)


# --- batch ---------------------------------------------------------------------------------------
CSV_COLUMNS = (
    "frame",
    "status",
    "error",
    "attempts",
    "width",
    "height",
    "batch_size",
    "client_ms",
    "total_ms",
    "queue_wait_ms",
    "inference_ms",
    "fov_source",
    "blind_fraction",
    "mean_confidence_in_fov",
    "mean_confidence_beyond_fov",
    "observed_fraction",
    "model_fraction",
    "fill_fraction",
)


def run_batch(args: argparse.Namespace) -> int:
    if args.url:
        raise CommandError(
            "batch streams frames over gRPC (CompleteStream): give the server's --grpc HOST:PORT, not --url "
            "(--url is for `fishdreamer complete`)"
        )
    if args.engine is None and not args.grpc:
        raise CommandError(
            "say where to complete the frames: --grpc HOST:PORT (a running `fishdreamer serve`), or --engine ray "
            "(a Ray cluster with --ray-address; without it a local Ray is started on this machine)"
        )
    if args.require_fov and (args.engine or "grpc") == "ray":
        raise CommandError("--require-fov is for --grpc (the server refuses such frames); --engine ray lacks it")
    engine = args.engine or "grpc"
    if engine == "grpc" and not args.grpc:
        raise CommandError("--engine grpc needs --grpc ADDR (a running server's gRPC address)")
    if engine == "ray" and args.grpc:
        raise CommandError("--grpc is for --engine grpc; --engine ray completes frames on Ray (--ray-address)")
    listing = not args.directory.endswith("/") and Path(args.directory).suffix == ".txt"
    if listing:
        images = _read_listing(Path(args.directory))
        remote = any("://" in image for image in images)
    else:
        remote = "://" in args.directory
        images = _list_uris(args.directory) if remote else _list_folder(Path(args.directory))
    if remote and engine != "ray":
        raise CommandError(f"{args.directory} names URIs: only --engine ray reads them; use local files")
    if (remote or listing) and args.out is None:
        raise CommandError(f"give --out for {args.directory}: the local folder the outputs go to")
    _refuse_clashing_outputs(args.directory, images)
    if not images:
        raise CommandError(f"{args.directory} holds no images ({', '.join(IMAGE_SUFFIXES)})")
    out_dir: Path = args.out or Path(args.directory) / "completed"
    _refuse_outputs_among_frames(images, out_dir)
    if engine == "grpc" and args.max_in_flight < 1:
        raise CommandError("--max-in-flight must be at least 1")
    writable_folder(out_dir, f"--out {out_dir}" if args.out else f"{out_dir} (the default output folder; give --out)")
    todo, earlier = resume(images, out_dir, args.overwrite, requested_outputs(args))
    unreadable = {image: reason for image in todo if (reason := unreadable_frame(image))}
    todo = [image for image in todo if image not in unreadable]
    if engine == "grpc":
        rows = asyncio.run(_stream_batch(args, [Path(p) for p in todo], out_dir)) if todo else []
    else:
        rows = _run_ray_batch(args, todo, out_dir)
    rows += [{"frame": _name(p), "status": "failed", "error": why, "attempts": 0} for p, why in unreadable.items()]
    rows_by_frame = {**earlier, **{row["frame"]: row for row in rows}}
    not_sent = {"status": "not_sent", "error": "no result came back for this frame"}
    all_rows = [rows_by_frame.get(_name(p), {"frame": _name(p), **not_sent}) for p in images]
    write_metrics_csv(out_dir, all_rows)
    failed = [row for row in all_rows if row.get("status") not in ("ok", "resumed")]
    resumed = f" ({len(earlier)} done in an earlier run)" if earlier else ""
    print(
        f"{len(all_rows) - len(failed)}/{len(all_rows)} frames completed{resumed}; outputs and metrics.csv in {out_dir}"
    )
    for row in failed[:10]:
        print(f"  failed {row['frame']}: {row.get('error')}")
    fallbacks = [row["frame"] for row in all_rows if row.get("fov_source") == "fallback"]
    if fallbacks:
        print(
            f"  {len(fallbacks)} frame(s) had no fisheye border (fov_source fallback in metrics.csv): the inscribed "
            "circle was assumed and the rest painted over (--require-fov refuses such frames): "
            + ", ".join(fallbacks[:5])
        )
    return 1 if failed else 0


def requested_outputs(args: argparse.Namespace) -> tuple[str, ...]:
    """Suffixes of the optional outputs a batch run asks for: a resumed frame must have them too."""
    asked = {"confidence_png": args.include_confidence, "source_png": args.include_source}
    return tuple(OUTPUT_SUFFIXES[key] for key, wanted in asked.items() if wanted)


def _name(path: str | Path) -> str:
    return str(path).rstrip("/").rsplit("/", 1)[-1]


def _refuse_clashing_outputs(source: str, images: list[str]) -> None:
    """Outputs are named by the frame's stem (``a_completed.png``): two frames with one stem would overwrite each
    other's (``a.png`` and ``a.jpg``, or ``a.png`` in two folders of a listing)."""
    by_stem: dict[str, str] = {}
    for image in images:
        stem = Path(_name(image)).stem
        if stem in by_stem:
            raise CommandError(
                f"{source}: {by_stem[stem]} and {image} would both write {stem}_* outputs; rename one, or complete "
                "them in separate runs with different --out folders"
            )
        by_stem[stem] = image


def _refuse_outputs_among_frames(images: list[str], out_dir: Path) -> None:
    """Outputs go straight into ``out_dir``: a frame listed from that folder means the next run would take the
    outputs (``a_completed.png``, …) for frames to complete."""
    out = os.path.realpath(out_dir)
    for image in images:
        if "://" not in image and os.path.realpath(os.path.dirname(os.path.abspath(image))) == out:
            raise CommandError(
                f"--out {out_dir} is the folder of the frames ({image}): a rerun would take the outputs for frames; "
                "give another folder (the default is DIR/completed)"
            )


def unreadable_frame(image: str) -> str | None:
    """Why a local frame cannot be sent (a missing file, a dangling link, a FIFO, a folder), or None: such a frame
    fails alone, listed with this reason, before either engine reads it (a FIFO would block the read)."""
    if "://" in image:
        return None  # a URI: the Ray engine reads it (one it cannot find is listed as failed after the job)
    try:
        mode = os.stat(image).st_mode
    except OSError as exc:
        if os.path.islink(image):
            return f"cannot read the frame: {image} is a dangling symbolic link (to {os.readlink(image)})"
        return f"cannot read the frame: {exc}"
    if not stat.S_ISREG(mode):
        kind = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "not a regular file"
        return f"cannot read the frame: {image} is {kind}, not an image file"
    return None


def _read_listing(listing: Path) -> list[str]:
    """A text file of frames, one path or URI per line (blank lines and # comments skipped)."""
    if not listing.is_file():
        raise CommandError(f"{listing} is not a file; give a folder, a URI or a .txt list of frames")
    lines = (line.strip() for line in listing.read_text().splitlines())
    return [line for line in lines if line and not line.startswith("#")]


def _list_folder(directory: Path) -> list[str]:
    if not directory.is_dir():
        raise CommandError(f"{directory} is not a directory")
    # every entry named like an image but a folder: a dangling link or a FIFO is then listed as a failed frame
    return [str(p) for p in sorted(directory.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES and not p.is_dir()]


def _list_uris(uri: str) -> list[str]:
    """Every image under a URI prefix (pyarrow's filesystems: s3://, gs://, hdfs://, file://)."""
    try:
        from pyarrow import fs
    except ImportError:
        raise CommandError("a URI source needs pyarrow (installed with 'ray[data]')") from None
    try:
        filesystem, root = fs.FileSystem.from_uri(uri)
        infos = filesystem.get_file_info(fs.FileSelector(root, recursive=False))
    except (OSError, ValueError) as exc:
        raise CommandError(f"cannot list {uri}: {exc}") from None
    scheme = uri.split("://", 1)[0]
    files = sorted(i.path for i in infos if i.type == fs.FileType.File and i.extension.lower() in SUFFIX_NAMES)
    return [f"{scheme}://{path.lstrip('/') if scheme != 'file' else path}" for path in files]


def frame_done(out_dir: Path, stem: str, required: tuple[str, ...] = ()) -> bool:
    """Outputs of a finished frame: the metrics JSON is written last (atomically), so it marks completion;
    ``required``: the suffixes of optional outputs this run asks for (a frame done without them is redone)."""
    needed = ("_completed.png", "_metrics.json", *required)
    return all((out_dir / f"{stem}{suffix}").is_file() for suffix in needed)


def resume(
    images: list[str], out_dir: Path, overwrite: bool, required: tuple[str, ...] = ()
) -> tuple[list[str], dict[str, dict[str, Any]]]:
    """(frames still to complete, metrics.csv rows of those already done) — every frame, with --overwrite."""
    if overwrite:
        return images, {}
    previous: dict[str, dict[str, Any]] = {}
    if (out_dir / "metrics.csv").is_file():
        with (out_dir / "metrics.csv").open(newline="") as handle:
            previous = {row["frame"]: row for row in csv.DictReader(handle) if row.get("status") == "ok"}
    todo, earlier = [], {}
    for image in images:
        name = _name(image)
        if frame_done(out_dir, Path(name).stem, required):
            earlier[name] = previous.get(name) or {"frame": name, "status": "resumed"}
        else:
            todo.append(image)
    return todo, earlier


def write_metrics_csv(out_dir: Path, rows: list[dict[str, Any]]) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    with (out_dir / "metrics.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def write_frame(name: str, out_dir: Path, completion: Any, attempts: int, client_ms: float) -> dict[str, Any]:
    """Write one completed frame's outputs (a fishdreamer_client Completion) and return its metrics.csv row."""
    write_outputs(Path(name), out_dir, completion.files(), dict(completion.wire))
    metrics = completion.metrics
    return {
        "frame": name,
        "status": "ok",
        "error": "",
        "attempts": attempts,
        "width": completion.width,
        "height": completion.height,
        "batch_size": metrics.batch_size,
        "client_ms": round(client_ms, 2),
        "total_ms": metrics.timings_ms.total,
        "queue_wait_ms": metrics.timings_ms.queue_wait,
        "inference_ms": metrics.timings_ms.inference,
        "fov_source": metrics.fov_source,  # "fallback": no fisheye border found, the inscribed circle assumed
        "blind_fraction": round(metrics.blind_fraction, 6),
        "mean_confidence_in_fov": round(metrics.mean_confidence_in_fov or 0.0, 6),
        "mean_confidence_beyond_fov": round(metrics.mean_confidence_beyond_fov or 0.0, 6),
        **{f"{name}_fraction": round(value, 6) for name, value in vars(metrics.source_fractions).items()},
    }


def frame_error_text(error: Any) -> str:
    """A FrameError as the metrics.csv ``error`` column shows it (both engines)."""
    return f"{error.code_name} {error.error}: {error.detail}"


def _run_ray_batch(args: argparse.Namespace, todo: list[str], out_dir: Path) -> list[dict[str, Any]]:
    from fishdreamer_client import Completion
    from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
    from tqdm import tqdm

    from service.batch.ray_batch import RayUnavailableError, complete_with_ray, connect
    from service.core.settings import ServiceSettings

    for flag, value, least in (("--replicas", args.replicas, 1), ("--batch-size", args.batch_size, 1)):
        if value < least:
            raise CommandError(f"{flag} must be at least {least}")
    overrides = {
        k: getattr(args, k)
        for k in ("weights", "runtime", "device", "precision", "torch_threads")
        if getattr(args, k) is not None
    }
    settings = ServiceSettings(**overrides)
    if not todo:
        return []
    try:
        connect(args.ray_address, announce=lambda note: print(note, file=sys.stderr, flush=True))
    except RayUnavailableError as exc:
        raise CommandError(str(exc)) from None
    # On a cluster, read local files on this (the driver's) node; workers need not see the folder.
    local = "local://" if args.ray_address else ""
    # absolute, not resolved: a symbolic link keeps its own name (Ray Data echoes the path it was given)
    paths = [p if "://" in p else f"{local}{os.path.abspath(p)}" for p in todo]
    model = {k: getattr(settings, k) for k in ("weights", "runtime", "device", "precision", "torch_threads")}
    rows = []
    with tqdm(total=len(todo), unit="frame", desc="completing") as progress:
        for outcome in complete_with_ray(
            paths,
            model=model,
            max_pixels=settings.max_pixels,
            replicas=args.replicas,
            batch_size=args.batch_size,
            cpus_per_replica=args.cpus_per_replica,
            gpus_per_replica=args.gpus_per_replica,
            include_confidence=args.include_confidence,
            include_source=args.include_source,
            fov_circle=_fov_from_args(args),
        ):
            name = _name(outcome.path)
            if outcome.response:
                completion = Completion.from_proto(pb.CompleteResponse.FromString(outcome.response))
                row = write_frame(name, out_dir, completion, attempts=1, client_ms=0.0)
                rows.append({**row, "client_ms": ""})  # no client round trip: frames never cross a network
            else:
                error = frame_error_text(pb.FrameError.FromString(outcome.error))
                rows.append({"frame": name, "status": "failed", "error": error, "attempts": 1})
            progress.update(1)
    returned = {row["frame"] for row in rows}
    return rows + [
        {"frame": _name(p), "status": "failed", "error": f"cannot read the frame: Ray Data found no file at {p}"}
        for p in todo
        if _name(p) not in returned
    ]


async def _stream_batch(args: argparse.Namespace, images: list[Path], out_dir: Path) -> list[dict[str, Any]]:
    """Every frame over one CompleteStream (fishdreamer-client: a bounded window, retries with back-off)."""
    from fishdreamer_client import AsyncGrpcClient, CompleteOptions, FishDreamerError, Frame, Retry, UnavailableError
    from tqdm import tqdm

    address, retries = args.grpc, args.retries

    def announce(error: FishDreamerError, retry: int, delay: float) -> None:
        note = f"{address}: {error.status} ({error.message}); retry {retry} of {retries} in {delay:.1f} s"
        print(note, file=sys.stderr)

    options = CompleteOptions(
        fov_circle=_fov_from_args(args),
        include_confidence=args.include_confidence,
        include_source=args.include_source,
        require_fov=True if args.require_fov else None,
    )
    retry = Retry(attempts=retries + 1, backoff_s=args.backoff)
    frames = [Frame(f"{index:06d}:{path.name}", path) for index, path in enumerate(images)]
    rows: dict[str, dict[str, Any]] = {}
    client = AsyncGrpcClient(
        address,
        retry=retry,
        on_retry=announce,
        max_message_bytes=_max_message_bytes(args),
        **Access.from_args(args).client_kw(),
    )
    async with client:
        try:
            await client.wait_connected(args.connect_timeout)
        except UnavailableError:
            raise CommandError(
                f"cannot reach a gRPC server at {address} within {args.connect_timeout:g} s "
                "(--connect-timeout); is `fishdreamer serve` running there, and is that its --grpc-port?"
            ) from None
        with tqdm(total=len(frames), unit="frame", desc="completing") as progress:
            try:
                async for result in client.stream(frames, options, window=args.max_in_flight):
                    name = result.frame_id.split(":", 1)[1]
                    if result.completion is not None:
                        rows[result.frame_id] = await asyncio.to_thread(
                            write_frame, name, out_dir, result.completion, result.attempts, result.latency_ms
                        )
                    else:
                        error = _stream_error_text(result.error, result.attempts)
                        row = {"frame": name, "status": "failed", "error": error, "attempts": result.attempts}
                        rows[result.frame_id] = row
                    progress.update(1)
            except FishDreamerError as exc:
                raise CommandError(f"{address} answered {exc.status}: {exc.message}") from None
    return [rows.get(frame.frame_id) or {"frame": Path(frame.image).name, "status": "not_sent"} for frame in frames]


def _stream_error_text(error: Exception | None, attempts: int) -> str:
    """A streamed frame's error as the metrics.csv ``error`` column shows it."""
    from fishdreamer_client import FishDreamerError

    if not isinstance(error, FishDreamerError):
        return f"cannot read the frame: {error}"
    text = f"{error.status} {error.code}: {error.message}"
    return f"{text} (after {attempts} attempts)" if error.retryable else text
