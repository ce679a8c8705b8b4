"""`egomocap export`: a capture as CSV or BVH (:mod:`egomocap.bags.export`)."""


from egomocap.bags.export import FORMATS, prediction_poses, recording_poses, write_bvh, write_csv


def add_export_command(commands):
    export = commands.add_parser("export", help="a recording's or an eval clip's world poses as BVH (avatars) or CSV")
    source = export.add_mutually_exclusive_group(required=True)
    source.add_argument("--recording", metavar="DIR", help="a rosbag2 with /ego/global_pose")
    source.add_argument("--predictions", metavar="NPZ", help="one clip file of `egomocap eval --save-predictions`")
    export.add_argument("--method", default="ours", help="with --predictions: the method's array (default ours)")
    export.add_argument("--fps", type=float, default=25.0, help="with --predictions: its frame rate (default 25)")
    export.add_argument("--format", choices=FORMATS, required=True)
    export.add_argument("--out", required=True, help="the file to write")
    export.set_defaults(run=_run_export)


def _run_export(args):
    if args.recording is not None:
        stamps, joints, _ = recording_poses(args.recording)
    else:
        stamps, joints = prediction_poses(args.predictions, args.method, args.fps)
    if args.format == "csv":
        write_csv(args.out, stamps, joints)
    else:
        write_bvh(args.out, stamps, joints)
    print(f"export: {args.out}: {len(stamps)} frames ({args.format})")
