"""`egomocap dataset`: real mocap -> egocentric sequences, with a split and a manifest
(:mod:`egomocap.synth.dataset`); ``--print-map`` shows how a file's skeleton was mapped."""

import sys
from pathlib import Path

from egomocap.cli.options import add_calibration_option
from egomocap.mocap.automap import map_as_yaml
from egomocap.mocap.load import find_joint_map, read_motion
from egomocap.synth.dataset import DEFAULT_MOCAP, build_dataset, default_mocap, summary_table
from egomocap.synth.headcam import HeadCamera
from egomocap.synth.slam_sim import SlamNoise


def add_dataset_command(commands):
    parser = commands.add_parser("dataset", help="real mocap -> egocentric sequences at 25 fps")
    parser.add_argument("--mocap", nargs="+",
                        help="BVH / ASF+AMC / AMP npy files or folders (default: the full data set's "
                             f"{', '.join(DEFAULT_MOCAP)})")
    parser.add_argument("--out", help="output folder (with --print-map: where the map file goes, default .)")
    parser.add_argument("--rig", help="built-in joint map to use instead of detecting it ('automatic': the map "
                                      "from joint names and motion)")
    parser.add_argument("--joint-map", help="YAML or JSON joint map for a rig without a built-in one")
    parser.add_argument("--print-map", metavar="FILE", help="show the joint map found for one mocap file (built-in "
                                                             "or automatic) and write it as a map file to edit")
    parser.add_argument("--skip-unknown", action="store_true",
                        help="convert what can be converted; list the files skipped and why")
    add_calibration_option(parser, "a fisheye calibration, to also report the joints inside its image circle", default="none")
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated SLAM")
    defaults = HeadCamera()
    parser.add_argument("--camera-forward", type=float, default=defaults.forward_m, help="metres ahead of the skull base")
    parser.add_argument("--camera-up", type=float, default=defaults.up_m, help="metres above the skull base")
    parser.add_argument("--camera-pitch", type=float, default=defaults.pitch_deg, help="degrees down from the head's forward axis")
    parser.add_argument("--slam-scale", type=float, default=SlamNoise().scale, help="monocular scale of the simulated SLAM")
    parser.set_defaults(run=_run_dataset)


def print_map(path, out_dir=".", rig=None, map_file=None):
    """The map :func:`~egomocap.mocap.load.find_joint_map` finds for one file as a map file's
    text, written to ``out_dir/<file stem>_joint_map.yaml``; returns (text, written path)."""
    motion = read_motion(path)
    joint_map, _, notes = find_joint_map(motion, path, rig, map_file)
    text = map_as_yaml(joint_map, notes)
    target = Path(out_dir) / f"{Path(path).stem}_joint_map.yaml"
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(text)
    return text, target


def _run_dataset(args):
    if args.print_map:
        text, target = print_map(args.print_map, args.out or ".", args.rig, args.joint_map)
        print(text, end="")
        print(f"wrote {target}: edit it and pass it as --joint-map", file=sys.stderr)
        return
    if not args.out:
        raise ValueError("--out is required (the output folder)")
    camera = HeadCamera(forward_m=args.camera_forward, up_m=args.camera_up, pitch_deg=args.camera_pitch)
    manifest = build_dataset(args.mocap or default_mocap(), args.out, camera=camera,
                             calibration=args.calibration, noise=SlamNoise(scale=args.slam_scale), seed=args.seed,
                             rig=args.rig, map_file=args.joint_map, skip_unknown=args.skip_unknown)
    print(summary_table(manifest))
