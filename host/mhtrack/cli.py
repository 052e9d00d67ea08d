"""The ``mhtrack`` command: one sub-command per job. Each handler imports what it needs, so that
``mhtrack config`` works without touching OpenCL."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _info(args) -> int:
    from mhtrack import device
    print(device.describe())
    return 0


def _config(args) -> int:
    from mhtrack import config
    if args.defaults:
        print(config.documented_toml(), end="")
        return 0
    cfg = config.load_config(args.check)
    print(f"{args.check}: valid" if args.check else "built-in defaults: valid")
    if args.show:
        print(config.dump_toml(cfg), end="")
    return 0


def _evaluate(args) -> int:
    from mhtrack import evaluation
    gt, tracks = evaluation.read_positions(args.gt), evaluation.read_positions(args.tracks)
    if args.area:
        gt, tracks = evaluation.within_area(gt, args.area), evaluation.within_area(tracks, args.area)
    metrics, per_target = evaluation.evaluate(gt, tracks, args.gate)
    if args.area:
        metrics["area"] = list(args.area)
    events = evaluation.read_events(args.events) if args.events else ()
    path = evaluation.write_report(metrics, per_target, args.out, events)
    print(evaluation.format_summary(metrics))
    print(f"wrote {path}, trajectories.png and {len(per_target)} target plots")
    return 0


def _track(args) -> int:
    from mhtrack import config, track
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
    from mhtrack import config, demo, evaluation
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
    from mhtrack.robustness import fusion_experiment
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
                                          "source": str(args.input)})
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


def _serve_config(args):
    from mhtrack import config
    cfg = config.load_config(args.config)
    if args.token is not None:
        cfg = config.with_value(cfg, "server.token", args.token)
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
    from mhtrack.snapshot import ReplayEngine, SourceError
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


def _client_value(text: str):
    import json
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _client(args) -> int:
    import json
    from mhtrack.client import Client, ClientError
    params = {}
    for item in args.args:
        key, sep, value = item.partition("=")
        if not sep or not key:
            print(f"mhtrack client: argument {item!r} is not KEY=VALUE", file=sys.stderr)
            return 2
        params[key] = _client_value(value)
    cmd = int(args.cmd) if args.cmd.isdigit() else args.cmd
    try:
        with Client(args.host, args.port, token=args.token or None, timeout=args.timeout) as client:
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


def _add_live_options(p) -> None:
    p.add_argument("--config", type=Path, metavar="CFG", help="TOML configuration")
    p.add_argument("--host", help="address to bind (default: [server] host, 127.0.0.1)")
    p.add_argument("--port", type=int, help="TCP port of the target server (default: [server] port, 7700)")
    p.add_argument("--http-port", type=int, help="dashboard port (default: [server] http_port, 7701; 0 = none)")
    p.add_argument("--token", help="token for control commands (default: [server] token)")
    p.add_argument("--images", type=Path, metavar="DIR",
                   help="simulator output folder with the camera images of a recorded run")
    p.add_argument("--standby", action="store_true", help="start in standby (a client's start runs it)")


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
            print("mhtrack simulate: give either SCENARIO.toml or --random N, not both", file=sys.stderr)
            return 2
        return _simulate_random(args)
    if args.scenario is None:
        print("mhtrack simulate: give a SCENARIO.toml to render, or --random N to write random scenarios",
              file=sys.stderr)
        return 2
    scenario = load_scenario(args.scenario)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mhtrack", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="list OpenCL platforms and devices and the one mhtrack would use")
    p.set_defaults(handler=_info)

    p = sub.add_parser("config", help="validate a configuration file or print the documented defaults")
    p.add_argument("--check", type=Path, metavar="FILE", help="TOML file to validate")
    p.add_argument("--defaults", action="store_true", help="print configs/default.toml")
    p.add_argument("--show", action="store_true", help="print the configuration in force")
    p.set_defaults(handler=_config)

    p = sub.add_parser("evaluate", help="match tracks to ground truth on the floor and write metrics and plots")
    p.add_argument("--gt", type=Path, required=True, help="ground truth CSV (frame,id,x,y,z)")
    p.add_argument("--tracks", type=Path, required=True, help="tracks CSV (frame,id,x,y,z,...)")
    p.add_argument("--out", type=Path, required=True, help="folder for metrics.json and target_<id>.png")
    p.add_argument("--gate", type=float, default=0.5, help="largest matching distance on the floor (m)")
    p.add_argument("--area", type=float, nargs=4, metavar=("XMIN", "YMIN", "XMAX", "YMAX"),
                   help="count only positions inside this floor area (m), e.g. the tracking area")
    p.add_argument("--events", type=Path, metavar="EVENTS", help="a run's events.jsonl: light changes, "
                   "background updates, losses and exits marked in trajectories.png")
    p.set_defaults(handler=_evaluate)

    p = sub.add_parser("demo", help="simulate the lab, track it, evaluate against the exact ground truth")
    p.add_argument("--out", type=Path, default=Path("runs") / "demo", help="folder for sim/, run/ and eval/")
    p.add_argument("--scenario", default="s5_2_1_four_targets",
                   help="a shipped scenario (configs/scenarios/<name>.toml) or a scenario file")
    p.add_argument("--frames", type=int, default=450, help="frames to simulate (default 450)")
    p.add_argument("--config", type=Path, metavar="CFG", help="tracker configuration (default: built-in)")
    p.add_argument("--quiet", action="store_true", help="no progress")
    p.set_defaults(handler=_demo)

    p = sub.add_parser("experiment-fusion", help="thesis 5.5: track a light drop with fusion and with colour "
                       "only, plot distances, likelihoods and weights, compare the errors")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the runs, plots and summary.json")
    p.add_argument("--scenario", default="s5_3_1_light_drop",
                   help="a shipped scenario (configs/scenarios/<name>.toml) or a scenario file to render")
    p.add_argument("--input", type=Path, metavar="SIM", help="track this simulator output instead of rendering")
    p.add_argument("--frames", type=int, metavar="N", help="frames to render and track (default: all)")
    p.add_argument("--config", type=Path, metavar="CFG", help="base tracker configuration (default: built-in "
                   "with the scenario's areas); [fusion] and [flow] enabled are set per run")
    p.add_argument("--stretch", type=int, default=100, metavar="F",
                   help="frames of the good- and bad-light stretches in likelihood.png (default 100)")
    p.add_argument("--quiet", action="store_true", help="no progress")
    p.set_defaults(handler=_experiment_fusion)

    p = sub.add_parser("track", help="track the people of a source folder and record the run")
    p.add_argument("--input", type=Path, required=True, metavar="DIR",
                   help="simulator output or any folder of per-camera videos/image sequences with calibration/")
    p.add_argument("--config", type=Path, metavar="CFG", help="TOML configuration (default: built-in)")
    p.add_argument("--out", type=Path, required=True, metavar="RUN", help="run folder to write")
    p.add_argument("--frames", type=int, help="stop after this many frame sets")
    p.add_argument("--video", action="store_true", help="also write RUN/annotated.mkv")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier run in RUN")
    p.add_argument("--seed", type=int, default=0, help="seed of the particle filters' random numbers")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(handler=_track)

    p = sub.add_parser("train-light", help="train the lighting classifier on labelled images (simulated by default)")
    p.add_argument("--out", type=Path, required=True, metavar="MODEL", help="model file to write (JSON)")
    p.add_argument("--data", type=Path, metavar="DIR", help="folder with labels.csv and images "
                   "(default: render --count images with the simulator)")
    p.add_argument("--count", type=int, default=1500, help="images to render when no --data is given")
    p.add_argument("--seed", type=int, default=0, help="seed of the rendering and of the held-out split")
    p.add_argument("--bins", type=int, default=32, help="bins N of the V histogram (lighting.bins)")
    p.add_argument("--variant", choices=("three", "bad-ok-good"), default="three",
                   help="insufficient/good/saturated, or the bad/ok/good variant of thesis 4.5.3")
    p.add_argument("--holdout", type=float, default=0.25, help="share of the images held out for the test")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_train_light)

    p = sub.add_parser("serve", help="run the tracker live on a source and serve its targets (TCP + dashboard)")
    p.add_argument("--input", required=True, metavar="SOURCE",
                   help="recorded run folder, simulator output folder, video file or camera index")
    _add_live_options(p)
    p.add_argument("--record", type=Path, metavar="RUN",
                   help="run folder to record to (default: runs/serve-<time> when [recorder] enabled)")
    p.set_defaults(handler=_serve)

    p = sub.add_parser("replay", help="serve a recorded run (RUN/tracks.csv, RUN/events.jsonl) as if live")
    p.add_argument("input", type=Path, metavar="RUN", help="the recorded run folder")
    _add_live_options(p)
    p.add_argument("--fps", type=float, help="frame rate (default: RUN/run.json's, else 25)")
    p.add_argument("--loop", action="store_true", help="start again after the last frame")
    p.add_argument("--record", type=Path, metavar="RUN2", help="record what is served to this run folder")
    p.set_defaults(handler=_replay)

    p = sub.add_parser("client", help="send one command to a target server and print the answer")
    p.add_argument("cmd", metavar="CMD", help="command name or number (mhtrack client commands lists them)")
    p.add_argument("args", nargs="*", metavar="KEY=VALUE", help="arguments; values are JSON or plain strings")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=7700)
    p.add_argument("--token", default="", help="token for control commands")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for each answer")
    p.add_argument("--count", type=int, default=10, help="subscribe: updates to print before exiting")
    p.add_argument("--compact", action="store_true", help="print the answer on one line")
    p.set_defaults(handler=_client)

    p = sub.add_parser("simulate", help="render a scenario: videos, calibrations, ground truth, lighting; "
                       "or write random scenarios (--random)")
    p.add_argument("scenario", type=Path, nargs="?", metavar="SCENARIO.toml", help="scenario file to render")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--frames", type=int, metavar="N", help="render N frames instead of the scenario's")
    p.add_argument("--random", type=int, metavar="N", help="write N random scenario files to DIR instead "
                   "of rendering (rooms, rigs, people, light: docs/simulator.md)")
    p.add_argument("--seed", type=int, default=0, help="--random: seed of the draw (default 0)")
    p.add_argument("--mix", choices=("full", "suite"), default="full", help="--random: the ranges drawn from: "
                   "full (2-8 cameras up to 1280x720, 1-15 people, 250-500 frames) or suite (the fixed suites': "
                   "2-6 cameras up to 800x600, 1-12 people, 200-300 frames); default full")
    p.add_argument("--cameras", type=_range, metavar="LO-HI", help="--random: number of cameras")
    p.add_argument("--people", type=_range, metavar="LO-HI", help="--random: number of people")
    p.add_argument("--scene-frames", type=_range, metavar="LO-HI", help="--random: frames per scene")
    p.add_argument("--masks", action="store_true", help="also write the target masks (DIR/masks/<camera>/)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier simulation in DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_simulate)

    p = sub.add_parser("simulate-lighting", help="render labelled training images for the lighting classifier")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--count", type=int, default=3000, metavar="N", help="number of images (default 3000)")
    p.add_argument("--seed", type=int, default=0, help="seed of all randomness (default 0)")
    p.add_argument("--resolution", type=int, nargs=2, default=(376, 240), metavar=("W", "H"),
                   help="image size (default 376 240)")
    p.add_argument("--overwrite", action="store_true", help="replace earlier images in DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_simulate_lighting)

    p = sub.add_parser("flow", help="TV-L1 optical flow of two frames, written as a Middlebury .flo file")
    p.add_argument("frame1", type=Path, metavar="FRAME1", help="first image (any format OpenCV reads; "
                   "converted to grey)")
    p.add_argument("frame2", type=Path, metavar="FRAME2", help="second image, same size")
    p.add_argument("--out", type=Path, required=True, metavar="FLOW.flo", help="flow from FRAME1 to FRAME2, "
                   "pixels, at FRAME1's resolution")
    p.add_argument("--vis", type=Path, metavar="FLOW.png", help="also write the Middlebury colour coding")
    p.add_argument("--preset", choices=("opencv", "realtime"), help="parameters (default: opencv, or the "
                   "[flow] section of --config)")
    p.add_argument("--config", type=Path, metavar="FILE", help="TOML configuration ([device], [flow])")
    p.add_argument("--image-scale", type=float, metavar="S", help="compute on the frames resampled by S "
                   "in (0, 1] (default 1); the flow is rescaled to FRAME1's resolution")
    p.set_defaults(handler=_flow)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mhtrack.camera import CalibrationError
    from mhtrack.config import ConfigError
    from mhtrack.evaluation import EvaluationError
    try:
        return args.handler(args)
    except (ConfigError, CalibrationError, EvaluationError) as exc:
        print(f"mhtrack {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mhtrack {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
