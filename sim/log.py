"""The flight log: a Replay written as MCAP that Foxglove opens (DESIGN.md, "Flight log (MCAP)").

Lifecycle (mcap's Writer): start (profile "", library "uav-ee-planner sim <version>"), register
the schemas and channels of sim.schemas.CHANNELS, attach the mission file and the plan byte for
byte, the ground users once at the first step, one message per step on every per-step topic,
the metadata records `uavsim.run` and `uavsim.results`, finish (summary and indexes). Chunks
are zstd-compressed (lz4, then none, when the compressor is not installed).

Time: log_time = publish_time = origin + k dt_ns, integer nanoseconds from a real UNIX-epoch
origin; every message's `timestamp {sec, nsec}` is that same instant.

The file is written under a temporary name in the destination folder and renamed when finished,
so a reader never sees a file that is being written. If the replay is interrupted
(KeyboardInterrupt, which the `sim` command also raises on SIGTERM), the steps written so far are
finished into an indexed file whose metadata says ``status: interrupted`` (with `n_steps` and
the results over those steps), renamed into place, and ReplayInterrupted is raised; on any other
error the temporary file is removed. A killed process leaves only the temporary file, never a
file under the requested name.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from mcap.writer import CompressionType, Writer

from mavlink_bridge.geodesy import local_to_geodetic
from planner.errors import OutputError
from sim import __version__
from sim import schemas as S
from sim.replay import Replay, summarise
from sim.vehicle import PHASES

LIBRARY = f"uav-ee-planner sim {__version__}"
_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"))
#: Steps between two calls of the progress callback.
PROGRESS_EVERY = 500


class ReplayInterrupted(KeyboardInterrupt):
    """The replay was interrupted; the log holds the first `steps` steps and says so."""

    def __init__(self, path: Path, steps: int, total: int):
        super().__init__(f"{path}: interrupted after {steps} of {total} steps; the log holds those "
                         "and its metadata says status interrupted")
        self.path, self.steps, self.total = path, steps, total


@dataclass(frozen=True)
class Attachment:
    """A file attached to the log as it was read: name, media type, bytes."""

    name: str
    media_type: str
    data: bytes


def _compression() -> CompressionType:
    try:
        import zstandard  # noqa: F401
        return CompressionType.ZSTD
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401
        return CompressionType.LZ4
    except ImportError:
        return CompressionType.NONE


def _strings(d: dict) -> dict[str, str]:
    """Metadata values as strings: numbers by repr, lists and dicts as JSON, None left out."""
    out = {}
    for k, v in d.items():
        if v is None:
            continue
        out[k] = v if isinstance(v, str) else _ENCODER.encode(v) if isinstance(v, (list, dict, bool)) else repr(v)
    return out


def _yaw_quaternions(velocity: np.ndarray) -> tuple[list[float], list[float]]:
    """z and w of the heading quaternion (yaw along the horizontal velocity, held while slow)."""
    speed = np.linalg.norm(velocity[:, :2], axis=1)
    yaw = np.arctan2(velocity[:, 1], velocity[:, 0])
    moving = speed > 0.1
    last = np.maximum.accumulate(np.where(moving, np.arange(len(yaw)), 0))
    yaw = np.where(moving[last], yaw[last], 0.0)
    return np.sin(0.5 * yaw).tolist(), np.cos(0.5 * yaw).tolist()


def _ground_users(r: Replay, stamp: dict) -> tuple[dict, dict]:
    users = r.scenario.users
    lat, lon = local_to_geodetic(users[:, 0], users[:, 1], r.mission.home)
    white = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
    entities = []
    for k, (x, y) in enumerate(users.tolist()):
        pose = {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
        label = {"position": {"x": x, "y": y, "z": 15.0}, "orientation": pose["orientation"]}
        entities.append({
            "timestamp": stamp, "frame_id": S.FRAME_MAP, "id": f"user-{k}", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [{"key": "user", "value": str(k)}],
            "arrows": [], "cubes": [], "cylinders": [], "lines": [], "triangles": [], "models": [],
            "spheres": [{"pose": pose, "size": {"x": 10.0, "y": 10.0, "z": 10.0},
                         "color": {"r": 0.1, "g": 0.5, "b": 1.0, "a": 0.9}}],
            "texts": [{"pose": label, "billboard": True, "font_size": 14.0, "scale_invariant": True,
                       "color": white, "text": f"user {k}"}]})
    features = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [float(b), float(a)]},
                 "properties": {"name": f"user {k}"}} for k, (a, b) in enumerate(zip(lat.tolist(), lon.tolist()))]
    geo = {"geojson": _ENCODER.encode({"type": "FeatureCollection", "features": features})}
    return {"deletions": [], "entities": entities}, geo


def run_metadata(r: Replay, origin_ns: int, n_steps: int, mission: Attachment | None,
                 plan: Attachment | None, status: str) -> dict[str, str]:
    """The `uavsim.run` record: what was run, with which settings (all values strings)."""
    cfg = r.flight.config
    return _strings({
        "sim_version": __version__, "time_origin_unix_ns": str(origin_ns), "dt_s": cfg.dt_s,
        "dt_ns": str(cfg.dt_ns), "n_steps": str(n_steps), "status": status,
        "mission_attachment": mission.name if mission else "", "planner_attachment": plan.name if plan else "",
        "home": [r.mission.home.lat_deg, r.mission.home.lon_deg, r.mission.home.alt_m],
        "users_m": [list(u) for u in r.scenario.users_m],
        "accel_mps2": cfg.accel_mps2, "accel_source": r.accel_source,
        "vehicle_config": {k: v for k, v in cfg.__dict__.items()},
        "power_model": "planner.power.propulsion_power gpecm (horizontal v, a) + climb W*max(v_z, 0)",
        "schedule": "plan, mapped by mission progress" if r.plan is not None else "best for the flown path (LP)",
        "end_action": r.flight.end_action,
    })


def write_log(r: Replay, path: str | Path, time_origin_ns: int, mission: Attachment | None = None,
              plan: Attachment | None = None, progress: Callable[[int, int], None] | None = None) -> dict:
    """Write the replay `r` to the MCAP file `path`; return the results written (uavsim.results).

    time_origin_ns: the UNIX time (ns) of step 0. mission, plan: the files to attach as read.
    progress(k, n) is called every PROGRESS_EVERY steps. See the module docstring for what an
    interruption leaves; raises OutputError when the folder cannot be written.
    """
    path = Path(path)
    if not isinstance(time_origin_ns, int) or time_origin_ns <= 0:
        raise OutputError(f"time origin: expected a positive integer of UNIX nanoseconds, got {time_origin_ns!r}")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent if str(path.parent) else ".")
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror})") from None
    done = 0
    interrupted = False
    try:
        with os.fdopen(fd, "wb") as stream:
            writer = Writer(stream, compression=_compression())
            writer.start(profile=S.PROFILE, library=LIBRARY)
            channels = {}
            for topic, schema in S.CHANNELS.items():
                sid = writer.register_schema(name=schema["title"], encoding=S.SCHEMA_ENCODING,
                                             data=json.dumps(schema, allow_nan=False).encode())
                channels[topic] = writer.register_channel(topic=topic, message_encoding=S.MESSAGE_ENCODING,
                                                          schema_id=sid)
            for att in (mission, plan):
                if att is not None:
                    writer.add_attachment(create_time=time_origin_ns, log_time=time_origin_ns, name=att.name,
                                          media_type=att.media_type, data=att.data)
            try:
                done = _write_messages(writer, channels, r, time_origin_ns, progress)
            except KeyboardInterrupt as exc:
                interrupted = True
                done = getattr(exc, "steps_done", 0)
            status = "interrupted" if interrupted else "complete"
            results = summarise(r, done)
            results["status"] = status
            writer.add_metadata(S.METADATA_RUN, run_metadata(r, time_origin_ns, done, mission, plan, status))
            writer.add_metadata(S.METADATA_RESULTS, _strings(results))
            writer.finish()
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise
    if interrupted:
        raise ReplayInterrupted(path, done, r.n_steps)
    return results


def _write_messages(writer: Writer, channels: dict[str, int], r: Replay, origin_ns: int,
                    progress: Callable[[int, int], None] | None) -> int:
    """One message per step on each per-step topic; returns the number of complete steps."""
    f = r.flight
    n = f.n_steps
    dt_ns = f.config.dt_ns
    home = r.mission.home
    pos, vel, acc = f.position_m, f.velocity_mps, f.acceleration_mps2
    for name, arr in (("position", pos), ("velocity", vel), ("acceleration", acc), ("power", r.total_w),
                      ("snr", r.snr_db), ("rate", r.rate_bps)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"replay: non-finite {name} (a bug: the log never carries NaN)")
    lat, lon = local_to_geodetic(pos[:, 0], pos[:, 1], home)

    def text(a) -> list[str]:  # float.__repr__, what json.dumps writes for a finite float
        return list(map(repr, np.asarray(a, dtype=float).ravel().tolist()))

    la, lo, x, y, z, alt = text(lat), text(lon), text(pos[:, 0]), text(pos[:, 1]), text(pos[:, 2]), \
        text(home.alt_m + pos[:, 2])
    vx, vy, vz, ax, ay, az = (text(c) for c in (*vel.T, *acc.T))
    qz, qw = (text(q) for q in _yaw_quaternions(vel))
    seq = f.item_seq.tolist()
    phase = [PHASES[i] for i in f.phase.tolist()]
    cmd = text(f.commanded_speed_mps)
    p = r.power
    blade, induced, parasite, climb, total, kappa = (text(c) for c in (p.blade_w, p.induced_w, p.parasite_w,
                                                                      r.climb_w, r.total_w, p.kappa))
    n_users = r.snr_db.shape[1]
    snr, rate = text(r.snr_db), text(r.rate_bps)
    sched, best = r.scheduled.tolist(), r.best.tolist()
    # Messages are JSON written through templates: the same text json.dumps(..., separators=(",", ":"),
    # allow_nan=False) gives (every number was checked finite above), at a fifth of the cost.
    stamp_t = '{"timestamp":{"sec":%d,"nsec":%d},"step":%d,'
    fix_t = stamp_t + ('"frame_id":"%s","latitude":%%s,"longitude":%%s,"altitude":%%s,'
                       '"position_covariance":[0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0],"position_covariance_type":0}'
                       % S.FRAME_UAV)
    pose_t = stamp_t + ('"frame_id":"%s","pose":{"position":{"x":%%s,"y":%%s,"z":%%s},'
                        '"orientation":{"x":0.0,"y":0.0,"z":%%s,"w":%%s}}}' % S.FRAME_MAP)
    state_t = stamp_t + ('"mission_item_index":%d,"phase":"%s","commanded_speed_mps":%s,'
                         '"position":{"latitude":%s,"longitude":%s,"altitude":%s,"x":%s,"y":%s},'
                         '"velocity":{"x":%s,"y":%s,"z":%s},"acceleration":{"x":%s,"y":%s,"z":%s}}')
    power_t = stamp_t + ('"total_w":%s,"components":{"blade_w":%s,"induced_w":%s,"parasite_w":%s,"climb_w":%s},'
                         '"thrust_to_weight":%s}')
    user_t = '{"id":%d,"snr_db":%s,"rate_bps":%s}'
    links_t = stamp_t + '"users":[%s],"scheduled_user":%d,"best_user":%d}'
    c_fix, c_pose, c_state, c_power, c_links = (channels[t] for t in S.PER_STEP_TOPICS)
    add = writer.add_message
    encode = _ENCODER.encode
    first = {"sec": origin_ns // 1_000_000_000, "nsec": origin_ns % 1_000_000_000}
    scene, geo = _ground_users(r, first)
    add(channels[S.TOPIC_GROUND_USERS], origin_ns, encode(scene).encode(), origin_ns, 0)
    add(channels[S.TOPIC_GROUND_USERS_MAP], origin_ns, encode(geo).encode(), origin_ns, 0)
    done = 0
    try:
        for k in range(n):
            t = origin_ns + k * dt_ns
            head = (t // 1_000_000_000, t % 1_000_000_000, k)
            add(c_fix, t, (fix_t % (*head, la[k], lo[k], alt[k])).encode(), t, k)
            add(c_pose, t, (pose_t % (*head, x[k], y[k], z[k], qz[k], qw[k])).encode(), t, k)
            add(c_state, t, (state_t % (*head, seq[k], phase[k], cmd[k], la[k], lo[k], z[k], x[k], y[k],
                                        vx[k], vy[k], vz[k], ax[k], ay[k], az[k])).encode(), t, k)
            add(c_power, t, (power_t % (*head, total[k], blade[k], induced[k], parasite[k], climb[k],
                                        kappa[k])).encode(), t, k)
            j = k * n_users
            users = ",".join([user_t % (i, snr[j + i], rate[j + i]) for i in range(n_users)])
            add(c_links, t, (links_t % (*head, users, sched[k], best[k])).encode(), t, k)
            done = k + 1
            if progress is not None and k % PROGRESS_EVERY == PROGRESS_EVERY - 1:
                progress(k + 1, n)
    except KeyboardInterrupt as exc:
        exc.steps_done = done  # steps 0..done-1 are complete; the next may be partly written
        raise
    return n
