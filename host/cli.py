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
    try:
        return args.handler(args)
    except (ConfigError, CalibrationError) as exc:
        print(f"mhtrack {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mhtrack {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
