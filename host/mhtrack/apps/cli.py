"""The ``mhtrack`` command: one sub-command per job. Each handler imports what it needs, so that
``mhtrack config`` works without touching OpenCL."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import reprlib
import sys
from pathlib import Path


def _info(args) -> int:
    from mhtrack import device
    print(device.describe())
    return 0


def _config(args) -> int:
    from mhtrack import config
    sys.stdout.reconfigure(encoding="utf-8")  # TOML, to be redirected to a file, is UTF-8 whatever the locale
    if args.defaults:
        print(config.documented_toml(), end="")
        return 0
    cfg = config.load_config(args.check)
    print(f"{args.check}: valid" if args.check else "built-in defaults: valid")
    if args.show:
        if cfg.server.token:  # the output is often pasted into issues or mails: the secret stays out
            print("# [server] token is set; left blank here (a secret)")
        print(config.dump_toml(config.without_token(cfg)), end="")
    return 0


def _evaluate(args) -> int:
    from mhtrack import evaluation
    if (args.tracks is None) == (args.detections is None):
        print("mhtrack evaluate: give one of --tracks and --detections", file=sys.stderr)
        return 2
    if args.detections is not None:
        return _evaluate_detections(args)
    gt = evaluation.read_positions(args.gt)
    tracks, segment = evaluation.read_tracks(args.tracks, args.segment)
    if args.area:
        gt, tracks = evaluation.within_area(gt, args.area), evaluation.within_area(tracks, args.area)
    metrics, per_target = evaluation.evaluate(gt, tracks, args.gate)
    if args.area:
        metrics["area"] = list(args.area)
    metrics["segment"] = segment
    events = evaluation.read_events(args.events, segment) if args.events else ()
    path = evaluation.write_report(metrics, per_target, args.out, events)
    print(evaluation.format_summary(metrics))
    print(f"wrote {path}, trajectories.png and {len(per_target)} target plots")
    return 0


def _evaluate_detections(args) -> int:
    import json

    from mhtrack import evaluation
    gt, found = evaluation.read_positions(args.gt), evaluation.read_detections(args.detections)
    if args.area:
        gt, found = evaluation.within_area(gt, args.area), evaluation.within_area(found, args.area, x_column=1)
    metrics = evaluation.detection_metrics(gt, found, args.gate)
    if args.area:
        metrics["area"] = list(args.area)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "detection_metrics.json"
    path.write_text(json.dumps(metrics, indent=1), encoding="utf-8")
    print(evaluation.format_detection_summary(metrics))
    print(f"wrote {path}")
    return 0


def _detect(args) -> int:
    from mhtrack import config
    from mhtrack.apps import detect
    from mhtrack.snapshot import SourceError
    cfg = config.load_config(args.config)
    try:
        summary = detect.run(args.input, cfg, args.out, frames=args.frames, maps=args.maps,
                             progress=not args.quiet, overwrite=args.overwrite)
    except (SourceError, FileExistsError) as exc:
        print(f"mhtrack detect: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out / 'detections.csv'}: {summary['detections']} detections in {summary['frames']} "
          f"frame sets; median {summary['ms_per_frame']:.1f} ms per frame set for detection")
    return 0


def _track(args) -> int:
    from mhtrack import config
    from mhtrack.apps import track
    from mhtrack.snapshot import SourceError
    cfg = config.load_config(args.config)
    try:
        medians = track.run(args.input, cfg, args.out, frames=args.frames, video=args.video or None,
                            progress=not args.quiet, overwrite=args.overwrite, seed=args.seed)
    except (SourceError, FileExistsError) as exc:
        print(f"mhtrack track: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: tracks.csv, events.jsonl, timings.json; median ms per frame: "
          + ", ".join(f"{k} {v:.1f}" for k, v in medians.items()))
    return 0


def _train_light(args) -> int:
    import tempfile
    from mhtrack.robustness import lighting
    data = args.data
    with tempfile.TemporaryDirectory() as tmp:
        if data is None:
            from mhtrack.simulator.lighting import generate_lighting_images
            data = generate_lighting_images(Path(tmp) / "images", args.count, args.seed, (188, 120),
                                            progress=not args.quiet)
        try:
            x, y = lighting.read_training_set(data, args.bins, args.variant)
            model, matrix, accuracy = lighting.train_and_evaluate(x, y, args.holdout, args.seed)
        except lighting.LightingModelError as exc:
            print(f"mhtrack train-light: {exc}", file=sys.stderr)
            return 2
    model.info.update(command=" ".join(["mhtrack train-light", *sys.argv[2:]]) if sys.argv[1:2] == ["train-light"]
                      else "mhtrack train-light", variant=args.variant, count=int(len(y)))
    model.save(args.out)
    print(lighting.format_confusion(matrix, model.classes))
    print(f"wrote {args.out}")
    return 0


def _demo(args) -> int:
    from mhtrack import config, evaluation
    from mhtrack.apps import demo
    from mhtrack.simulator.render import SimulatorError
    from mhtrack.snapshot import SourceError
    cfg = config.load_config(args.config) if args.config else None
    try:
        metrics = demo.run(args.out, args.scenario, args.frames, cfg, progress=not args.quiet)
    except (FileNotFoundError, SimulatorError, SourceError) as exc:
        print(f"mhtrack demo: {exc}", file=sys.stderr)
        return 2
    print(f"scenario {args.scenario}: simulated into {args.out}/sim, tracked into {args.out}/run, "
          f"evaluated into {args.out}/eval (inside the tracking area)")
    print(evaluation.format_summary(metrics))
    return 0


def _experiment_fusion(args) -> int:
    from mhtrack import config
    from mhtrack.apps import fusion_experiment
    from mhtrack.simulator.render import SimulatorError
    from mhtrack.snapshot import SourceError
    cfg = config.load_config(args.config) if args.config else None
    if args.frames is not None and args.frames < 1:
        print(f"mhtrack experiment-fusion: --frames must be at least 1, got {args.frames}", file=sys.stderr)
        return 2
    if args.input is not None and not (args.input / "scenario.toml").is_file():
        print(f"mhtrack experiment-fusion: {args.input}: not a simulator output folder (no scenario.toml)",
              file=sys.stderr)
        return 2
    try:
        summary = fusion_experiment.run(args.out, args.scenario, args.frames, cfg, sim=args.input,
                                        progress=not args.quiet, stretch=args.stretch)
    except (FileNotFoundError, SimulatorError, SourceError) as exc:
        print(f"mhtrack experiment-fusion: {exc}", file=sys.stderr)
        return 2
    print(fusion_experiment.format_table(summary))
    print(f"wrote {args.out}: summary.json, likelihood.png, weights.png, fusion/ and colour/")
    return 0


def _live(args, engine, cfg, record) -> int:
    from mhtrack.server import LiveServer, serve
    recorder = None
    if record is not None:
        from mhtrack.recorder import Recorder
        recorder = Recorder(record, meta={"fps": engine.fps, "cameras": list(engine.cameras),
                                          "source": str(args.input)}, settings=cfg.recorder)
    server = LiveServer(engine, cfg, recorder=recorder, state="standby" if args.standby else "running",
                        host=args.host, port=args.port, http_port=args.http_port,
                        dashboard=args.http_port != 0)
    try:
        serve(server, announce=lambda text: print(text, flush=True))
    finally:
        if recorder is not None:
            recorder.close()
            print(f"mhtrack: recorded to {record}", file=sys.stderr)
    return 0


ENV_TOKEN = "MHTRACK_TOKEN"


def given_token(args) -> str | None:
    """The token a command was given, so that it need not show in ``ps``: ``--token``, else the
    contents of ``--token-file`` (the two exclude each other), else ``$MHTRACK_TOKEN``; None where
    none was (a server then takes ``[server] token``). The file holds the token on one line
    (surrounding whitespace ignored); one unreadable, empty or of more lines raises ConfigError."""
    from mhtrack.config import ConfigError
    if args.token is not None:
        return args.token
    if args.token_file is not None:
        try:
            token = args.token_file.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise ConfigError([f"cannot read the token file ({exc.strerror})"], str(args.token_file)) from None
        except UnicodeDecodeError as exc:
            raise ConfigError([f"the token file is not UTF-8 text (byte {exc.start})"],
                              str(args.token_file)) from None
        if not token:
            raise ConfigError(["the token file is empty"], str(args.token_file))
        if "\n" in token or "\r" in token:
            raise ConfigError(["the token file must hold the token on one line"], str(args.token_file))
        return token
    return os.environ.get(ENV_TOKEN) or None


def _serve_config(args):
    from mhtrack import config
    cfg = config.load_config(args.config)
    token = given_token(args)
    if token is not None:
        cfg = config.with_value(cfg, "server.token", token)
    return cfg


def _serve(args) -> int:
    import time
    from mhtrack.server import open_engine
    from mhtrack.snapshot import SourceError
    cfg = _serve_config(args)
    try:
        engine = open_engine(args.input, cfg, images=args.images)
    except SourceError as exc:
        print(f"mhtrack serve: {exc}", file=sys.stderr)
        return 2
    for warning in getattr(engine, "warnings", ()):
        print(f"mhtrack serve: warning: {warning}", file=sys.stderr)
    record = args.record
    if record is None and cfg.recorder.enabled:
        record = Path("runs") / time.strftime("serve-%Y%m%d-%H%M%S")
    return _guarded("serve", lambda: _live(args, engine, cfg, record))


def _replay(args) -> int:
    from mhtrack.replay import ReplayEngine
    from mhtrack.snapshot import SourceError
    cfg = _serve_config(args)
    try:
        engine = ReplayEngine(args.input, args.images, cfg, fps=args.fps, loop=args.loop)
    except SourceError as exc:
        print(f"mhtrack replay: {exc}", file=sys.stderr)
        return 2
    return _guarded("replay", lambda: _live(args, engine, cfg, args.record))


def _guarded(command: str, fn) -> int:
    """Errors a user causes at start-up (a port in use, an existing recording) as one line."""
    try:
        return fn()
    except (OSError, ValueError, OverflowError) as exc:
        print(f"mhtrack {command}: {exc}", file=sys.stderr)
        return 2


def _client_int(literal: str) -> int:
    """An integer literal the protocol carries (64 bits); else ValueError. ``int()`` of a literal
    raises past 4300 digits, and none of more than 20 can be in range anyway."""
    from mhtrack.server.protocol import INT_MAX, INT_MIN
    value = int(literal) if len(literal) <= len(str(INT_MIN)) else None
    if value is None or not INT_MIN <= value <= INT_MAX:
        raise ValueError("integers must lie in [-2**63, 2**63 - 1]")
    return value


class _NotJson(Exception):
    pass


def _client_value(text: str):
    """``text`` as JSON, else as a plain string (NaN and Infinity are not JSON, so strings too).
    ValueError for JSON that the protocol cannot carry."""
    import json

    def number(literal):
        value = float(literal)
        if not math.isfinite(value):
            raise ValueError("numbers must lie within a float's range")
        return value

    def constant(name):
        raise _NotJson

    try:
        return json.loads(text, parse_int=_client_int, parse_float=number, parse_constant=constant)
    except (json.JSONDecodeError, _NotJson):
        return text
    except RecursionError:
        raise ValueError("nested too deeply") from None


def _client(args) -> int:
    import json
    from mhtrack.client import Client, ClientError
    params = {}
    for item in args.args:
        key, sep, value = item.partition("=")
        if not sep or not key:
            print(f"mhtrack client: argument {reprlib.repr(item)} is not KEY=VALUE", file=sys.stderr)
            return 2
        try:
            params[key] = _client_value(value)
        except ValueError as exc:
            print(f"mhtrack client: argument {reprlib.repr(key)}: {exc}", file=sys.stderr)
            return 2
    cmd = args.cmd
    if cmd.isascii() and cmd.isdigit():  # a command number
        try:
            cmd = _client_int(cmd)
        except ValueError as exc:
            print(f"mhtrack client: command {reprlib.repr(cmd)}: {exc}", file=sys.stderr)
            return 2
    try:
        with Client(args.host, args.port, token=given_token(args), timeout=args.timeout) as client:
            result = client.request(cmd, **params)
            print(json.dumps(result, indent=None if args.compact else 1))
            if cmd in ("subscribe", 5):
                for update in client.updates(args.count):
                    print(json.dumps(update), flush=True)
    except ClientError as exc:
        print(f"mhtrack client: {exc}", file=sys.stderr)
        return 1 if exc.code != "connection" else 2
    except TimeoutError as exc:
        print(f"mhtrack client: {exc}", file=sys.stderr)
        return 1
    return 0


def _port(text: str) -> int:
    """A TCP port to connect to (the resolver takes 99999 as 34463, without a word)."""
    if text.isascii() and text.isdigit() and len(text) <= 5 and 1 <= int(text) <= 65535:
        return int(text)
    raise argparse.ArgumentTypeError(f"expected a TCP port, 1-65535, got {reprlib.repr(text)}")


MAX_CLIENT_TIMEOUT_S = 86400


def _timeout(text: str) -> float:
    """Seconds to wait: finite and positive, as a socket takes them, and not beyond a day."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= MAX_CLIENT_TIMEOUT_S:
        raise argparse.ArgumentTypeError(f"expected seconds, more than 0 and at most {MAX_CLIENT_TIMEOUT_S}, "
                                         f"got {reprlib.repr(text)}")
    return value


def _range(text: str) -> tuple[int, int]:
    """``LO-HI`` or ``N`` as an inclusive integer range."""
    lo, sep, hi = text.partition("-")
    try:
        lo, hi = int(lo), int(hi) if sep else int(lo)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO-HI or N (integers), got {text!r}") from None
    if not 0 <= lo <= hi:
        raise argparse.ArgumentTypeError(f"expected 0 <= LO <= HI, got {text!r}")
    return lo, hi


def _simulate_random(args) -> int:
    import dataclasses
    from mhtrack.simulator.random_scenes import Mix, write_random_suite
    mix = Mix.suite() if args.mix == "suite" else Mix()
    changes = {k: v for k, v in (("cameras", args.cameras), ("people", args.people),
                                 ("frames", args.scene_frames)) if v is not None}
    try:
        mix = dataclasses.replace(mix, **changes)
        paths = write_random_suite(args.out, args.random, args.seed, mix, overwrite=args.overwrite)
    except (ValueError, FileExistsError) as exc:
        print(f"mhtrack simulate: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"wrote {len(paths)} scenario files to {args.out} (render one with: mhtrack simulate "
              f"{paths[0]} --out DIR)")
    return 0


def _simulate(args) -> int:
    from mhtrack.simulator.render import SimulatorError
    from mhtrack.simulator.scenario import load_scenario
    from mhtrack.simulator.writer import simulate
    if args.random is not None:
        if args.scenario is not None:
            print("mhtrack simulate: give either SCENARIO or --random N, not both", file=sys.stderr)
            return 2
        return _simulate_random(args)
    if args.scenario is None:
        print("mhtrack simulate: give a SCENARIO to render, or --random N to write random scenarios",
              file=sys.stderr)
        return 2
    path = args.scenario
    if not path.exists():  # a shipped scenario's name, as demo --scenario takes it
        from mhtrack.apps.demo import scenario_path
        try:
            path = scenario_path(str(path))
        except FileNotFoundError as exc:
            if path.suffix != ".toml":
                print(f"mhtrack simulate: {exc}", file=sys.stderr)
                return 2
            # a file name: load_scenario says what is wrong with it
    scenario = load_scenario(path)
    try:
        out = simulate(scenario, args.out, args.frames, masks=args.masks, overwrite=args.overwrite,
                       progress=not args.quiet)
    except SimulatorError as exc:
        print(f"mhtrack simulate: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"wrote {out}")
    return 0


def _simulate_lighting(args) -> int:
    from mhtrack.simulator.lighting import generate_lighting_images
    from mhtrack.simulator.render import SimulatorError
    try:
        out = generate_lighting_images(args.out, args.count, args.seed, tuple(args.resolution),
                                       overwrite=args.overwrite, progress=not args.quiet)
    except SimulatorError as exc:
        print(f"mhtrack simulate-lighting: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"wrote {out}")
    return 0


def _flow(args) -> int:
    import cv2
    import numpy as np

    from mhtrack import config, flowio
    from mhtrack.device import ENV_DEVICE, Device, DeviceError, KernelBuildError
    from mhtrack.ops.tvl1 import PRESETS, TVL1Flow, params_from_config

    def fail(message: str) -> int:
        print(f"mhtrack flow: {message}", file=sys.stderr)
        return 2

    frames = []
    for path in (args.frame1, args.frame2):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
        if image is None:
            return fail(f"{path}: cannot read this image" if path.exists() else f"{path}: no such file")
        frames.append(image)
    if frames[0].shape != frames[1].shape:
        return fail(f"the frames differ in size: {args.frame1} is {frames[0].shape[1]}x{frames[0].shape[0]}, "
                    f"{args.frame2} is {frames[1].shape[1]}x{frames[1].shape[0]}")
    cfg = config.load_config(args.config)
    if args.preset is not None:
        params = PRESETS[args.preset]
    elif args.config is not None:
        params = params_from_config(cfg.flow)
    else:
        params = PRESETS["opencv"]
    scale = args.image_scale if args.image_scale is not None else 1.0
    if not 0 < scale <= 1:
        return fail(f"--image-scale must be in (0, 1], got {scale}")
    h, w = frames[0].shape
    try:
        device = Device(os.environ.get(ENV_DEVICE) or cfg.device.name)  # the variable overrides the config
        flow = TVL1Flow(device, 1, h, w, params, image_scale=scale)
        flow.compute_pair(frames[0][None], frames[1][None])
        result = flow.read(full_resolution=True)[0]
    except (DeviceError, KernelBuildError, ValueError) as exc:
        return fail(str(exc))
    try:
        flowio.write_flo(args.out, result)
        if args.vis is not None and not cv2.imwrite(str(args.vis), flowio.flow_to_colour(result)[..., ::-1]):
            return fail(f"{args.vis}: cannot write the picture (unknown extension or unwritable folder)")
    except flowio.FlowFileError as exc:
        return fail(str(exc))
    mag = np.hypot(result[..., 0], result[..., 1])
    print(f"{args.out}: {w}x{h} flow, mean |u| {mag.mean():.3f} px, max {mag.max():.3f} px, "
          f"{int(flow.iterations()[0])} iterations")
    return 0


DESCRIPTION = """\
mhtrack tracks people in 3D from calibrated cameras that watch a floor area (a shared workspace of
people and robots): it finds everyone who walks in and keeps each one's identity and position
through occlusion, look-alike clothing and changes of light, with OpenCL kernels on a GPU or the
CPU. It also simulates such scenes with exact ground truth, scores runs against it, and serves the
targets live to robots over TCP and to people through a web dashboard.

Start with 'mhtrack demo'; 'mhtrack COMMAND --help' describes a command, what it writes and its
options with their defaults."""

# (group, command, one line): the epilog of 'mhtrack --help', in this order
COMMANDS = (
    ("start here", "demo", "simulate the lab, track it and evaluate the tracks"),
    ("offline", "simulate", "render a scenario with its ground truth (or --random)"),
    ("offline", "track", "track the people of a source folder, record the run"),
    ("offline", "evaluate", "score tracks (or detections) against ground truth: metrics and plots"),
    ("offline", "detect", "find the people of each frame set as detection does, no tracking"),
    ("live", "serve", "track live and serve the targets (TCP, dashboard)"),
    ("live", "replay", "serve a recorded run as if it were live"),
    ("live", "client", "send one command to a target server, print the answer"),
    ("set-up and tools", "info", "list the OpenCL devices and the one mhtrack would use"),
    ("set-up and tools", "config", "validate a configuration or print the defaults"),
    ("set-up and tools", "simulate-lighting", "render labelled images for the lighting classifier"),
    ("set-up and tools", "train-light", "train the lighting classifier on (simulated) images"),
    ("set-up and tools", "flow", "TV-L1 optical flow of two frames, as a .flo file"),
    ("experiments", "experiment-fusion", "thesis 5.5: a light drop, fusion vs colour only"),
)


def _epilog() -> str:
    width = max(len(name) for _, name, _ in COMMANDS) + 2
    lines, group = ["commands:"], None
    for g, name, summary in COMMANDS:
        if g != group:
            lines.append(f"  {g}:")
            group = g
        lines.append(f"    {name:<{width}}{summary}")
    return "\n".join(lines)


def version() -> str:
    """The installed package's version; the source tree's ``mhtrack.__version__`` when mhtrack
    runs uninstalled (``pyproject.toml`` takes its version from there: one source)."""
    from importlib import metadata
    try:
        return metadata.version("mhtrack")
    except metadata.PackageNotFoundError:
        from mhtrack import __version__
        return __version__


class HelpFormatter(argparse.HelpFormatter):
    """Help text of every command: descriptions in paragraphs (blank lines between them; lines
    that start with a space, like examples, as they are), and each option's default appended as
    ``(default: X)`` unless it has none (None, a flag's False) or its help already names it."""

    def __init__(self, prog: str):
        import shutil
        width = min(100, shutil.get_terminal_size().columns - 2)
        super().__init__(prog, max_help_position=32, width=max(60, width))

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        import textwrap
        paragraphs = []
        for para in text.strip("\n").split("\n\n"):
            if para.startswith(" ") or "\n " in para:  # a list or examples: as written
                paragraphs.append("\n".join(indent + line for line in para.splitlines()))
            else:
                paragraphs.append(textwrap.fill(" ".join(para.split()), width, initial_indent=indent,
                                                subsequent_indent=indent, break_on_hyphens=False))
        return "\n\n".join(paragraphs)

    def _get_help_string(self, action) -> str:
        text = action.help or ""
        default = action.default
        if (default is None or default is False or default is argparse.SUPPRESS or "default" in text
                or not action.option_strings):
            return text
        shown = " ".join(map(str, default)) if isinstance(default, (list, tuple)) else str(default)
        return f"{text} (default: {shown.replace('%', '%%')})"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose sub-command parsers are at hand (``commands``) for their errors."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self.commands: dict[str, argparse.ArgumentParser] = {}


def _command(sub, name: str, description: str, handler, examples: str = "") -> argparse.ArgumentParser:
    summary = next(s for _, n, s in COMMANDS if n == name)
    p = sub.add_parser(name, help=summary, description=description,
                       epilog=f"examples:\n{examples}" if examples else None, formatter_class=HelpFormatter)
    p.set_defaults(handler=handler)
    return p


def _add_quiet(p) -> None:
    p.add_argument("-q", "--quiet", action="store_true", help="print no progress")


def _add_source_options(p, out_metavar: str, out_help: str) -> None:
    """--input, --out, --config and --frames of the commands that run over a source folder."""
    p.add_argument("--input", type=Path, required=True, metavar="DIR",
                   help="simulator output or any folder of per-camera videos/image sequences with calibration/")
    p.add_argument("--out", type=Path, required=True, metavar=out_metavar, help=out_help)
    p.add_argument("--config", type=Path, metavar="CONFIG", help="TOML configuration (default: built-in)")
    p.add_argument("--frames", type=int, metavar="N", help="stop after N frame sets (default: all)")


def _add_token_options(p, fallback: str) -> None:
    """--token and --token-file, of which one at most; :func:`given_token` reads them."""
    group = p.add_mutually_exclusive_group()
    group.add_argument("--token", help="token for control commands; every local user sees it in ps, so "
                       "prefer --token-file or the MHTRACK_TOKEN variable")
    group.add_argument("--token-file", type=Path, metavar="FILE",
                       help=f"read the token from FILE, its one line (default: $MHTRACK_TOKEN, else {fallback})")


def _add_live_options(p) -> None:
    p.add_argument("--config", type=Path, metavar="CONFIG", help="TOML configuration (default: built-in)")
    p.add_argument("--host", help="address to bind (default: [server] host, 127.0.0.1)")
    p.add_argument("--port", type=int, help="TCP port of the target server (default: [server] port, 7700)")
    p.add_argument("--http-port", type=int, help="dashboard port (default: [server] http_port, 7701; 0 = none)")
    _add_token_options(p, "[server] token, else one made at start and printed")
    p.add_argument("--images", type=Path, metavar="DIR",
                   help="simulator output folder with the camera images of a recorded run")
    p.add_argument("--standby", action="store_true", help="start in standby (a client's start runs it)")


def _positional_or_option(p, name: str, option: str, metavar: str, required: bool, **kwargs) -> None:
    """A value that may be given positionally (the older form) or as ``--option`` (the one style of
    the other commands); :func:`parse_args` merges the two into ``option``'s name."""
    p.add_argument(f"_{name}", nargs="?", metavar=metavar, **kwargs)
    p.add_argument(f"--{option}", dest=option, metavar=metavar, type=kwargs.get("type"),
                   help=f"the same as {metavar}")
    p.set_defaults(_positional=(f"_{name}", option, metavar, required))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mhtrack", description=DESCRIPTION, epilog=_epilog(),
                     usage="mhtrack [-h] [--version] COMMAND [OPTIONS]")
    parser.add_argument("--version", action="version", version=f"mhtrack {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", help=argparse.SUPPRESS, prog="mhtrack",
                                parser_class=argparse.ArgumentParser)

    p = _command(sub, "demo", """\
The simulated lab end to end: render a scenario of the thesis (by default §5.2.1: four people
entering two at a time under four ceiling cameras) into OUT/sim, track it into OUT/run and
evaluate the tracks against the exact ground truth inside the tracking area into OUT/eval
(metrics.json, a plot per person, trajectories.png). Prints the CLEAR-MOT metrics and a line per
person. A minute or two on a 2-core CPU.""", _demo, """\
  mhtrack demo
  mhtrack demo --scenario s5_3_1_light_drop --frames 1200 --out runs/light""")
    p.add_argument("--out", type=Path, default=Path("runs") / "demo", metavar="DIR",
                   help="folder for sim/, run/ and eval/")
    p.add_argument("--scenario", default="s5_2_1_four_targets", metavar="NAME|FILE",
                   help="a shipped scenario (configs/scenarios/NAME.toml) or a scenario file")
    p.add_argument("--frames", type=int, default=450, metavar="N", help="frames to simulate and track")
    p.add_argument("--config", type=Path, metavar="CONFIG", help="tracker configuration (default: built-in "
                   "with the scenario's areas)")
    _add_quiet(p)

    p = _command(sub, "simulate", """\
Render a scenario (a TOML file of room, cameras, people and lights: docs/simulator.md) into a
folder that track, serve and experiment-fusion read: DIR/calibration/<camera>.yml,
DIR/<camera>/000000.png ... (lossless frames), DIR/gt.csv (the exact floor position of every
person per frame), DIR/lighting.csv (the true light class per camera and frame), a copy
DIR/scenario.toml and, with --masks, DIR/masks/<camera>/ (which person each pixel shows).

With --random N, write N random scenario files to DIR instead of rendering (rooms, rigs, people
and light drawn from ranges; the draw is a function of --seed).""", _simulate, """\
  mhtrack simulate --scenario s5_2_1_four_targets --out sim --frames 200
  mhtrack simulate my_scene.toml --out sim
  mhtrack simulate --random 20 --seed 1 --out scenes""")
    _positional_or_option(p, "scenario", "scenario", "SCENARIO", False, type=Path,
                          help="scenario file to render, or a shipped scenario's name (configs/scenarios/)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--frames", type=int, metavar="N", help="render N frames (default: the scenario's)")
    p.add_argument("--masks", action="store_true", help="also write the person masks (DIR/masks/<camera>/)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier simulation in DIR")
    p.add_argument("--random", type=int, metavar="N", help="write N random scenario files to DIR instead "
                   "of rendering (docs/simulator.md)")
    p.add_argument("--seed", type=int, default=0, help="--random: seed of the draw")
    p.add_argument("--mix", choices=("full", "suite"), default="full", help="--random: the ranges drawn from: "
                   "full (2-8 cameras up to 1280x720, 1-15 people, 250-500 frames) or suite (the fixed suites': "
                   "2-6 cameras up to 800x600, 1-12 people, 200-300 frames)")
    p.add_argument("--cameras", type=_range, metavar="LO-HI", help="--random: number of cameras (default: the mix's)")
    p.add_argument("--people", type=_range, metavar="LO-HI", help="--random: number of people (default: the mix's)")
    p.add_argument("--scene-frames", type=_range, metavar="LO-HI",
                   help="--random: frames per scene (default: the mix's)")
    _add_quiet(p)

    p = _command(sub, "track", """\
Track the people seen by the cameras of a source folder (the simulator's output, or your own:
calibration/<camera>.yml and one video or image folder per camera; docs/own_cameras.md) and
record the run: RUN/tracks.csv (a row per target and frame: position, velocity, cue weights),
RUN/events.jsonl (registrations, losses, exits, light changes, background updates, camera
problems), RUN/timings.json (milliseconds per stage and frame), RUN/config.toml (the configuration
in force, with the areas taken from the input), RUN/run.json and RUN/top_view.png (the tracks on
the floor, with the ground truth in grey when the source has gt.csv); with --video also
RUN/annotated.mkv. Prints the median time per frame of each stage.""", _track, """\
  mhtrack track --input sim --out run
  mhtrack evaluate --gt sim/gt.csv --tracks run/tracks.csv --out eval \\
      --events run/events.jsonl""")
    _add_source_options(p, "RUN", "run folder to write")
    p.add_argument("--video", action="store_true", help="also write RUN/annotated.mkv")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier run in RUN")
    p.add_argument("--seed", type=int, default=0, help="seed of the particle filters' random numbers")
    _add_quiet(p)

    p = _command(sub, "evaluate", """\
Match the tracks of a run to the ground truth frame by frame on the floor (CLEAR-MOT: a track
within --gate metres of a person, kept from the last frame or assigned by the Hungarian method)
and report MOTA, MOTP, IDF1, identity switches, false positives and misses, and per person the
RMSE and standard deviation of the error in x and y. Writes OUT/metrics.json, OUT/target_<id>.png
(a person's X, Y and error over time) and OUT/trajectories.png (a row per person; with --events,
the events of a track on its person's row and the run's own events, such as light changes, on
every row). Prints the metrics and a line per person.

With --detections instead of --tracks (the output of detect), score detections without identities
as on Wildtrack: MODA, MODP, precision and recall, each frame's detections assigned to its people
within --gate by the Hungarian method; writes OUT/detection_metrics.json.""", _evaluate, """\
  mhtrack evaluate --gt sim/gt.csv --tracks run/tracks.csv --out eval \\
      --events run/events.jsonl
  mhtrack evaluate --gt sim/gt.csv --detections det/detections.csv --out eval
  mhtrack evaluate --gt sim/gt.csv --tracks run/tracks.csv --out eval \\
      --area 0.5 0.5 5.5 4.5""")
    p.add_argument("--gt", type=Path, required=True, metavar="CSV", help="ground truth CSV (frame,id,x,y,z)")
    p.add_argument("--tracks", type=Path, metavar="CSV", help="tracks CSV (frame,id,x,y,z,...)")
    p.add_argument("--detections", type=Path, metavar="CSV", help="detections CSV (frame,x,y,score) of detect, "
                   "instead of --tracks")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder for metrics.json, target_<id>.png and trajectories.png")
    p.add_argument("--gate", type=float, default=0.5, metavar="M", help="largest matching distance on the floor (m)")
    p.add_argument("--area", type=float, nargs=4, metavar=("XMIN", "YMIN", "XMAX", "YMAX"),
                   help="count only positions inside this floor area (m), e.g. the tracking area "
                   "(default: everywhere)")
    p.add_argument("--events", type=Path, metavar="JSONL", help="a run's events.jsonl: registrations, losses, "
                   "exits, light changes, background updates and camera problems marked in trajectories.png")
    p.add_argument("--segment", type=int, metavar="N", help="the segment of a recording to score, one pass of "
                   "the source (serve's start after stop begins a new one; default: the only one)")

    p = _command(sub, "detect", """\
Find the people in each frame set of a source folder as the tracker's detection does, with no
tracking: the peaks of the probabilistic occupancy map (the foreground of all views explained at
once by people standing on floor cells) whose box is filled in enough views, or with
detector.occupancy_map = false in --config the thesis's floor scan. OUT/detections.csv
(frame,x,y,score: metres, and the expected number of people within a cell's reach, or the box's
mean fill; one row per detection after non-maximum suppression); with --maps also
OUT/maps/NNNNNN.png, each frame set's map on the floor (x to the right, y up) with its detections
circled and, where the source has gt.csv, the people crossed. Score it with evaluate --detections.""",
                 _detect, """\
  mhtrack detect --input sim --out det --maps
  mhtrack evaluate --gt sim/gt.csv --detections det/detections.csv --out det""")
    _add_source_options(p, "DIR", "folder for detections.csv and maps/")
    p.add_argument("--maps", action="store_true", help="also write OUT/maps/NNNNNN.png")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier detections.csv in OUT")
    _add_quiet(p)

    p = _command(sub, "serve", """\
Run the tracker live on a source folder and serve its targets: newline-delimited JSON over TCP
(--port; commands, floor zones, safety distances: docs/protocol.md) and a web dashboard over HTTP
(--http-port). A recorded run folder (one with tracks.csv) is replayed instead, as replay does.
Records what it serves to --record RUN (tracks.csv, events.jsonl, run.json), or to
runs/serve-<time> when the configuration's [recorder] enabled is set. Runs until Ctrl-C.

Control commands need a token. Without one given or configured it makes one, prints it once with
a link that logs the dashboard in (once, within 5 minutes), and keeps it, readable by you only, in
$XDG_RUNTIME_DIR/mhtrack/token-PORT (else ~/.local/state/mhtrack/) while it runs, for client
--token-file.""", _serve, """\
  mhtrack serve --input sim --token-file ~/.mhtrack-token
  mhtrack client get_targets --port 7700""")
    p.add_argument("--input", required=True, metavar="SOURCE",
                   help="recorded run folder, simulator output folder or folder of per-camera videos")
    _add_live_options(p)
    p.add_argument("--record", type=Path, metavar="RUN",
                   help="run folder to record to (default: runs/serve-<time> when [recorder] enabled)")

    p = _command(sub, "replay", """\
Serve a recorded run (RUN/tracks.csv, RUN/events.jsonl, as track and serve write them) as if it
were live, at the run's frame rate: the same TCP server and dashboard as serve, without
tracking, to develop and test clients against a known run. With --images, the dashboard shows
the camera images of the simulator folder the run was tracked from. Writes nothing unless
--record is given. Runs until Ctrl-C.""", _replay, """\
  mhtrack replay run --loop
  mhtrack replay --input run --images sim --port 7710""")
    _positional_or_option(p, "run", "input", "RUN", True, type=Path, help="the recorded run folder")
    _add_live_options(p)
    p.add_argument("--fps", type=float, help="frame rate (default: RUN/run.json's, else 25)")
    p.add_argument("--loop", action="store_true", help="start again after the last frame")
    p.add_argument("--record", type=Path, metavar="RUN2", help="record what is served to this run folder")

    p = _command(sub, "client", """\
Send one command to a target server (mhtrack serve or replay) and print its JSON answer; with
subscribe, then print --count pushed lines (updates, events, heartbeats), one per line.
Arguments are KEY=VALUE, the values JSON or plain strings; 'mhtrack client commands' lists the
commands, their numbers and arguments (docs/protocol.md). Options may come before or after the
command. Exit status 1 when the server answers with an error or does not answer in time, 2 when it
cannot be reached.""", _client, """\
  mhtrack client get_targets --port 7700
  mhtrack client --compact get_targets 'fields=["id", "position"]' ids=[2]
  mhtrack client subscribe events=false --count 50
  MHTRACK_TOKEN=secret mhtrack client standby""")
    p.add_argument("cmd", metavar="CMD", help="command name or number")
    p.add_argument("args", nargs="*", metavar="KEY=VALUE", help="arguments of the command")
    p.add_argument("--host", default="127.0.0.1", help="address of the server")
    p.add_argument("--port", type=_port, default=7700, help="TCP port of the server")
    _add_token_options(p, "none")
    p.add_argument("--timeout", type=_timeout, default=5.0, metavar="S",
                   help=f"seconds to wait for each answer, at most {MAX_CLIENT_TIMEOUT_S}")
    p.add_argument("--count", type=int, default=10, metavar="N", help="subscribe: pushed lines to print before exiting")
    p.add_argument("--compact", action="store_true", help="print the answer on one line")

    p = _command(sub, "info", """\
List the OpenCL platforms and devices of this machine and the one mhtrack would use: the
configuration's [device] name, or the MHTRACK_DEVICE environment variable, which overrides it.
Writes nothing.""", _info)

    p = _command(sub, "config", """\
Check a TOML configuration file (unknown sections or keys and out-of-range values are errors,
with a suggestion for a misspelt key), or print the documented defaults to start a site's file
from (docs/configuration.md). Writes nothing; --defaults and --show print TOML on stdout.""", _config, """\
  mhtrack config --defaults > site.toml
  mhtrack config --check site.toml --show""")
    p.add_argument("--check", type=Path, metavar="FILE", help="TOML file to validate (default: the built-in "
                   "configuration)")
    p.add_argument("--defaults", action="store_true", help="print configs/default.toml, every key documented")
    p.add_argument("--show", action="store_true", help="print the configuration in force, the token left "
                   "blank")

    p = _command(sub, "simulate-lighting", """\
Render labelled training images for the lighting classifier: the lab under many light levels,
clothing colours, camera placements and gains, balanced across the classes insufficient, good and
saturated. Writes DIR/images/*.png, DIR/labels.csv (file, label, true intensity, light scale,
gain, noise gain) and DIR/scenario.toml (the arguments); train-light --input DIR trains on
them.""", _simulate_lighting, """\
  mhtrack simulate-lighting --out light --count 3000
  mhtrack train-light --input light --out lighting.json""")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--count", type=int, default=3000, metavar="N", help="number of images")
    p.add_argument("--seed", type=int, default=0, help="seed of all randomness")
    p.add_argument("--resolution", type=int, nargs=2, default=(376, 240), metavar=("W", "H"), help="image size")
    p.add_argument("--overwrite", action="store_true", help="replace earlier images in DIR")
    _add_quiet(p)

    p = _command(sub, "train-light", """\
Train the lighting classifier (thesis §4.5: a histogram of the V channel of a camera's image,
classified as insufficient, good or saturated) on labelled images, by default --count images
rendered by the simulator, test it on a held-out share and write the model (JSON) that the
configuration's [lighting] model loads. Prints the confusion matrix on the held-out images.""",
                 _train_light, """\
  mhtrack train-light --out lighting.json
  mhtrack train-light --input light --variant bad-ok-good --out lighting.json""")
    p.add_argument("--out", type=Path, required=True, metavar="MODEL", help="model file to write (JSON)")
    p.add_argument("--input", "--data", dest="data", type=Path, metavar="DIR", help="folder with labels.csv and "
                   "images, as simulate-lighting writes it (default: render --count images with the simulator)")
    p.add_argument("--count", type=int, default=1500, metavar="N", help="images to render when no --input is given")
    p.add_argument("--seed", type=int, default=0, help="seed of the rendering and of the held-out split")
    p.add_argument("--bins", type=int, default=32, metavar="N", help="bins of the V histogram ([lighting] bins)")
    p.add_argument("--variant", choices=("three", "bad-ok-good"), default="three",
                   help="insufficient/good/saturated, or the bad/ok/good variant of thesis 4.5.3")
    p.add_argument("--holdout", type=float, default=0.25, metavar="SHARE",
                   help="share of the images held out for the test")
    _add_quiet(p)

    p = _command(sub, "flow", """\
Compute the TV-L1 optical flow from FRAME1 to FRAME2 with mhtrack's OpenCL kernels (the flow cue
of the tracker) and write it as a Middlebury .flo file (two float32 per pixel: u, v in pixels, at
FRAME1's resolution); with --vis also its Middlebury colour coding. Prints the mean and largest
displacement and the iterations run.""", _flow, """\
  mhtrack flow a.png b.png --out ab.flo --vis ab.png""")
    p.add_argument("frame1", type=Path, metavar="FRAME1", help="first image (any format OpenCV reads; "
                   "converted to grey)")
    p.add_argument("frame2", type=Path, metavar="FRAME2", help="second image, same size")
    p.add_argument("--out", type=Path, required=True, metavar="FLOW.flo", help="flow from FRAME1 to FRAME2")
    p.add_argument("--vis", type=Path, metavar="FLOW.png", help="also write the Middlebury colour coding")
    p.add_argument("--preset", choices=("opencv", "realtime"), help="parameters (default: opencv, or the "
                   "[flow] section of --config)")
    p.add_argument("--config", type=Path, metavar="CONFIG", help="TOML configuration ([device], [flow]; "
                   "default: built-in)")
    p.add_argument("--image-scale", type=float, metavar="S", help="compute on the frames resampled by S "
                   "in (0, 1] (default: 1); the flow is rescaled to FRAME1's resolution")

    p = _command(sub, "experiment-fusion", """\
The thesis's §5.5 experiment in one command: render a light-drop sequence (by default §5.3.1: two
people, the lamps drop to the insufficient class at frame 1000), track it twice, with fusion of
the colour and flow cues and with colour only, and compare. Writes OUT/sim/ (unless --input names
a simulator folder), OUT/fusion/ and OUT/colour/ (per mode the run, the recorded distances,
likelihoods and an evaluation), OUT/likelihood.png, OUT/weights.png and OUT/summary.json; prints
a table of the errors, losses and exits of both modes.""", _experiment_fusion, """\
  mhtrack experiment-fusion --out runs/fusion
  mhtrack experiment-fusion --input sim --frames 600 --out runs/fusion""")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the runs, plots and summary.json")
    p.add_argument("--scenario", default="s5_3_1_light_drop", metavar="NAME|FILE",
                   help="a shipped scenario (configs/scenarios/NAME.toml) or a scenario file to render")
    p.add_argument("--input", type=Path, metavar="SIM", help="track this simulator output instead of rendering")
    p.add_argument("--frames", type=int, metavar="N", help="frames to render and track (default: all)")
    p.add_argument("--config", type=Path, metavar="CONFIG", help="base tracker configuration (default: built-in "
                   "with the scenario's areas); [fusion] and [flow] enabled are set per run")
    p.add_argument("--stretch", type=int, default=100, metavar="F",
                   help="frames of the good- and bad-light stretches in likelihood.png")
    _add_quiet(p)

    parser.commands = dict(sub.choices)
    return parser


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """``argv`` parsed by :func:`build_parser`'s parser, and then: the arguments of ``client``
    gathered from wherever they stand among its options (``client get_targets --port P ids=[2]``),
    and a value given positionally or by its option (``replay RUN``, ``replay --input RUN``)
    merged. Usage errors exit with status 2, as argparse's do."""
    parser = build_parser()
    args, extras = parser.parse_known_args(argv)
    command = parser.commands.get(args.command, parser)
    if extras:
        if args.command == "client" and not any(x.startswith("-") for x in extras):
            args.args += extras
        else:
            command.error(f"unrecognized arguments: {' '.join(extras)}")
    if hasattr(args, "_positional"):
        positional, option, metavar, required = args._positional
        given, by_option = getattr(args, positional), getattr(args, option)
        if given is not None and by_option is not None and given != by_option:
            command.error(f"{metavar} given twice, as {given} and as --{option} {by_option}")
        setattr(args, option, by_option if by_option is not None else given)
        if required and getattr(args, option) is None:
            command.error(f"the following arguments are required: {metavar} (or --{option} {metavar})")
        delattr(args, positional)
        delattr(args, "_positional")
    return args


@contextlib.contextmanager
def _warnings_in_one_line(command: str, category: type[Warning]):
    """Within: warnings of ``category`` printed as ``mhtrack COMMAND: warning: ...``, like the
    command's other warnings, not with Python's file and line; any other warning as Python does."""
    import warnings
    python_shows = warnings.showwarning

    def show(message, cat, filename, lineno, file=None, line=None):
        if issubclass(cat, category):
            print(f"mhtrack {command}: warning: {message}", file=sys.stderr)
        else:
            python_shows(message, cat, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = python_shows


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.command is None:
        build_parser().print_help(sys.stderr)
        return 2
    from mhtrack.camera import CalibrationError
    from mhtrack.config import ConfigError
    from mhtrack.device import DeviceError
    from mhtrack.evaluation import EvaluationError
    from mhtrack.recorder import RecordingWarning
    from mhtrack.robustness.lighting import LightingModelError
    try:
        with _warnings_in_one_line(args.command, RecordingWarning):
            return args.handler(args)
    except (ConfigError, CalibrationError, EvaluationError, DeviceError, LightingModelError) as exc:
        print(f"mhtrack {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mhtrack {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
