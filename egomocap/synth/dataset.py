"""`egomocap dataset`: real mocap -> egocentric sequences at 25 fps, with a split and a manifest.

Per clip, ``<clip>.npz`` holds ``local`` (T, 15, 3) camera-frame metres, ``global`` (T, 15, 3)
world metres, ``cam_to_world`` (T, 4, 4), ``camera_from_head`` (4, 4), ``fps``, ``source``,
``subject``, ``rig``, ``split``; ``slam/<clip>.tum`` is the simulated SLAM trajectory of the
camera (tracked frames only) and ``manifest.json`` lists everything with the settings used, the
minutes of mocap per source set and per split (``summary``) and the files left out (``excluded``).

World frame per clip: z up, the floor at z = 0 (the lowest toe heights of the clip, less the
toe joint's height above the sole), and the first frame's neck above the origin.

Split: by performer, so that no performer of the val or test split is seen in training. The
shared data has few performers, so each is assigned in :data:`FIXED_SPLITS`: the most varied one,
CMU subject 02 (walk, run, jump, punch, bend over, swordplay, wash), is the test set; subject 005
(walk, ballet) and the Indian dance are val; the rest are train: CMU subjects 01, 006, 007 and
08-14, the salsa couple, the AMP clips (retargeted from CMU subjects 01, 07, 08, 09, 49 and 55,
none of them in val or test) and the five HDM05 actors. CMU subjects are compared by number, so
"05" of one set is "005" of another. Any other performer goes to train, val or test by a stable
hash of its id (80/10/10).

Sources: the given files and folders, by default the full data set's mocap (:data:`DEFAULT_MOCAP`).
Files that ``rigs/sets.yaml`` excludes are left out and listed in the manifest with the reason.
"""

import json
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ego_msgs_py.fisheye import load_camera
from ego_msgs_py.transforms import align, apply_transform
from egomocap.data.paths import full_data
from egomocap.mocap.clip import MocapError
from egomocap.mocap.load import find_mocap_files, load_clip
from egomocap.mocap.rigs import set_override
from egomocap.synth.headcam import HeadCamera, egocentric_views
from egomocap.synth.slam_sim import SlamNoise, simulate_slam, write_tum

# By performer (see performer_of): CMU subject numbers, acRNN's groups, "amp", the HDM05 actors.
FIXED_SPLITS = {"2": "test", "5": "val", "indian": "val",
                "1": "train", "6": "train", "7": "train", "salsa": "train", "amp": "train",
                "8": "train", "9": "train", "10": "train", "12": "train", "13": "train", "14": "train",
                "bd": "train", "bk": "train", "dg": "train", "mm": "train", "tr": "train"}
SPLITS = ("train", "val", "test")
TOE_HEIGHT_M = 0.03  # the toe joint sits about this far above the sole
FPS = 25.0
# The full data set's mocap, relative to its folder, that `egomocap dataset` converts by default.
# mocap_more/unmapped_rigs stays out on purpose: no built-in joint map fits its rig yet (BVH with
# CMU's ASF joint names), so it would stop the build.
DEFAULT_MOCAP = ("mocap", "mocap_more/hdm05_cuts", "mocap_more/cmu_bvh_daz")


def performer_of(subject):
    """The performer a clip's subject id names: CMU subject numbers without their sets' zero
    padding ("02", "005", "08" -> "2", "5", "8"), any other id as it is."""
    return str(int(subject)) if subject.isdigit() else subject


def split_of(subject):
    performer = performer_of(subject)
    if performer in FIXED_SPLITS:
        return FIXED_SPLITS[performer]
    bucket = zlib.crc32(performer.encode()) % 10
    return "test" if bucket == 0 else "val" if bucket == 1 else "train"


def default_mocap():
    """The folders of :data:`DEFAULT_MOCAP` in the full data set (ValueError when it is absent)."""
    root = full_data()
    return [root / folder for folder in DEFAULT_MOCAP]


def normalise_world(clip):
    """Shift the clip so the floor is z = 0 and the first neck is above the origin (in place)."""
    toes = clip.joints[:, [10, 14], 2]
    floor = np.percentile(toes.min(axis=1), 1.0) - TOE_HEIGHT_M
    shift = np.array([-clip.joints[0, 0, 0], -clip.joints[0, 0, 1], -floor])
    clip.joints = clip.joints + shift
    clip.head_position = clip.head_position + shift
    return clip


def slam_seed(clip_name, seed):
    return zlib.crc32(f"{clip_name}:{seed}".encode())


def slam_errors_mm(local, global_joints, cam_to_world, slam, window=100):
    """What SLAM alone costs: the camera position error, and the Global MPJPE of the true local
    pose moved to world by the SLAM poses ("+SLAM" with a perfect estimator), each after the
    similarity alignment per ``window`` frames of Global MPJPE; tracked frames only."""
    camera_errors, joint_errors = [], []
    for start in range(0, len(cam_to_world), window):
        tracked = slam.tracked[start:start + window]
        if tracked.sum() < 3:
            continue
        truth = cam_to_world[start:start + window, :3, 3][tracked]
        estimate = slam.cam_to_world[start:start + window, :3, 3][tracked]
        camera_errors.append(np.linalg.norm(align(estimate, truth) - truth, axis=-1))
        moved = apply_transform(slam.cam_to_world[start:start + window][tracked], local[start:start + window][tracked])
        target = global_joints[start:start + window][tracked]
        joint_errors.append(np.linalg.norm(align(moved, target) - target, axis=-1).ravel())
    if not camera_errors:
        return float("nan"), float("nan")
    return 1000.0 * float(np.concatenate(camera_errors).mean()), 1000.0 * float(np.concatenate(joint_errors).mean())


def egocentric_clip(path, camera=HeadCamera(), rig=None, map_file=None):
    """One mocap file -> (clip in its normalised world, local (T, 15, 3), cam_to_world (T, 4, 4)) at 25 fps."""
    clip = normalise_world(load_clip(path, rig=rig, map_file=map_file, fps=FPS))
    local, cam_to_world = egocentric_views(clip, camera)
    return clip, local, cam_to_world


def build_dataset(mocap_paths, out_dir, camera=HeadCamera(), calibration=None, noise=SlamNoise(),
                  seed=0, rig=None, map_file=None, progress=print, skip_unknown=False):
    """Convert every mocap file under ``mocap_paths`` but those ``rigs/sets.yaml`` excludes;
    returns the manifest (also written). ``skip_unknown``: a file that cannot be converted (a rig
    neither a built-in nor the automatic map fits, a damaged file) is listed under ``skipped``
    with the reason instead of stopping the batch."""
    out_dir = Path(out_dir)
    files = find_mocap_files(mocap_paths)
    if not files:
        raise ValueError(f"no mocap files (.bvh, .amc, AMP .npy) under {', '.join(map(str, mocap_paths))}")
    reasons = {path: set_override(path).get("exclude") for path in files}
    excluded = [{"source": str(path), "reason": reason} for path, reason in reasons.items() if reason]
    for entry in excluded:
        progress(f"excluded {entry['source']}: {entry['reason']}")
    cam = load_camera(calibration) if calibration else None
    (out_dir / "slam").mkdir(parents=True, exist_ok=True)

    clips, skipped = [], []
    for path in (path for path in files if not reasons[path]):
        try:
            clip, local, cam_to_world = egocentric_clip(path, camera, rig, map_file)
        except MocapError as error:
            if not skip_unknown:
                raise
            skipped.append({"source": str(path), "reason": str(error)})
            progress(f"skipped {error}")
            continue
        split = split_of(clip.subject)
        np.savez_compressed(
            out_dir / f"{clip.name}.npz", local=local.astype(np.float32), **{"global": clip.joints.astype(np.float32)},
            cam_to_world=cam_to_world, camera_from_head=camera.camera_from_head(), fps=FPS,
            source=str(path), subject=clip.subject, rig=clip.rig, split=split)
        slam = simulate_slam(cam_to_world, FPS, noise, seed=slam_seed(clip.name, seed))
        write_tum(out_dir / "slam" / f"{clip.name}.tum", slam.times, slam.cam_to_world)
        camera_error, global_error = slam_errors_mm(local, clip.joints, cam_to_world, slam)
        entry = {
            "clip": clip.name, "file": f"{clip.name}.npz", "slam": f"slam/{clip.name}.tum",
            "source": str(path), "set": clip.source_set, "subject": clip.subject, "rig": clip.rig, "split": split,
            "source_fps": clip.source_fps, "frames": clip.frames, "seconds": round(clip.duration, 3),
            "slam_tracked_fraction": round(float(slam.tracked.mean()), 4),
            "slam_camera_error_mm": round(camera_error, 2),
            "slam_only_global_mpjpe_mm": round(global_error, 2),
        }
        if cam is not None:
            _, valid = cam.project(local, return_mask=True)
            entry["joints_in_view_fraction"] = round(float(valid.mean()), 4)
        clips.append(entry)
        progress(f"{clip.name}: {clip.frames} frames ({split})")

    manifest = {
        "fps": FPS,
        "camera": asdict(camera),
        "calibration": str(calibration) if calibration else None,
        "slam_noise": asdict(noise),
        "seed": seed,
        "splits": {s: sorted(c["clip"] for c in clips if c["split"] == s) for s in SPLITS},
        "summary": dataset_summary(clips),
        "excluded": excluded,
        "clips": clips,
    }
    if skip_unknown:
        manifest["skipped"] = skipped
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return manifest


def _minutes(frames):
    return round(frames / FPS / 60, 2)


def _totals(clips):
    frames = sum(clip["frames"] for clip in clips)
    return {"clips": len(clips), "frames": frames, "minutes": _minutes(frames)}


def dataset_summary(clips):
    """How much mocap the dataset holds: clips, frames at 25 fps and minutes per source set (with
    its rigs and its minutes per split), per split and in all."""
    sources = {}
    for set_name in sorted({clip["set"] for clip in clips}):
        of_set = [clip for clip in clips if clip["set"] == set_name]
        sources[set_name] = {
            **_totals(of_set), "rigs": sorted({clip["rig"] for clip in of_set}),
            "minutes_per_split": {split: _minutes(sum(c["frames"] for c in of_set if c["split"] == split))
                                  for split in SPLITS}}
    return {"sources": sources,
            "splits": {split: _totals([clip for clip in clips if clip["split"] == split]) for split in SPLITS},
            "all": _totals(clips)}


def summary_table(manifest):
    """Markdown tables of the manifest's summary: minutes of mocap per source set (and per split
    within it), then clips, frames and minutes per split; the excluded files after them."""
    summary = manifest["summary"]
    split_columns = " | ".join(f"{split} min" for split in SPLITS)
    lines = [f"| source | rig | clips | frames (25 fps) | minutes | {split_columns} |",
             "|---|---|---|---|---|" + "---|" * len(SPLITS)]
    for set_name, source in summary["sources"].items():
        per_split = " | ".join(f"{source['minutes_per_split'][s]:.2f}" for s in SPLITS)
        lines.append(f"| {set_name} | {', '.join(source['rigs'])} | {source['clips']} | {source['frames']} | "
                     f"{source['minutes']:.2f} | {per_split} |")
    lines += ["", "| split | clips | frames (25 fps) | minutes |", "|---|---|---|---|"]
    for key, totals in [*summary["splits"].items(), ("all", summary["all"])]:
        lines.append(f"| {key} | {totals['clips']} | {totals['frames']} | {totals['minutes']:.2f} |")
    lines += [f"excluded: {entry['source']}: {entry['reason']}" for entry in manifest["excluded"]]
    lines += [f"skipped: {entry['reason']}" for entry in manifest.get("skipped", [])]
    return "\n".join(lines)
