"""The replay jobs behind ``p3dx replay`` (no printing; :mod:`tools.replay` is the CLI).

Layer: tools.jobs (uses p3dx, p3dx.emulator and controller; reads run folders through
:mod:`controller.runfolder`). :func:`run_replay_emulator` and :func:`run_replay_controller`
are the jobs: load, compare, write the comparison CSV (and a figure); the comparisons
themselves are:

- :func:`replay_against_emulator`: re-send a capture's client commands, cycle by cycle, to
  a fresh in-process :class:`~p3dx.emulator.Emulator` clocked as the lockstep serve loop is
  (tick a SIP; apply the commands that followed it; advance one cycle; tick the next), and
  compare the emulator's odometry with the recorded SIPs. Lockstep is deterministic, so a
  capture of the emulator itself replays exactly with the same dynamics.
- :func:`replay_controller`: re-run a run's control law offline. The recorded SIPs go
  through the real :class:`p3dx.Robot` conversion (odometry unwrapping, clamping and
  quantising of commands) via :class:`controller.runfolder.RecordedClient`, and the real
  :class:`controller.loop.ControlLoop` with the law :func:`tools.jobs.track.prepare` builds from
  summary.json; its rows and wire commands are compared with log.csv and the capture.

Poses are compared in each stream's first-SIP frame (translation and heading removed), so a
robot whose odometry did not start at zero still lines up with an emulator that does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from controller import runfolder
from controller.runfolder import (
    LoadedCapture,
    RecordedClient,
    decode_sip_record,
    identity_and_config,
    recorded_dynamics,
)
from p3dx.errors import P3dxError, ProtocolError
from p3dx.params import RobotParams, params_for, wrap_angle
from p3dx.protocol import Command, MotorSIP, PacketType, decode_command, decode_sip, encode_command
from p3dx.recording import CaptureRecord

_SIP_TYPES = (PacketType.SIP_STOPPED, PacketType.SIP_MOVING)
_CYCLE_S = 0.1


class ReplayError(P3dxError, ValueError):
    """A capture or run directory that cannot be replayed (one line, names the file)."""


def load_capture(path: str | Path) -> LoadedCapture:
    """:func:`controller.runfolder.load_capture`, its errors as :class:`ReplayError`."""
    try:
        return runfolder.load_capture(path)
    except runfolder.RunFolderError as exc:
        raise ReplayError(str(exc)) from None


# --- odometry in a stream's first-SIP frame ----------------------------------------------------
class _Track:
    """Pose of one SIP stream relative to its first SIP: (x m, y m, theta rad), and speeds."""

    def __init__(self, params: RobotParams) -> None:
        from p3dx.robot import Odometry

        self.params = params
        self._odo = Odometry(params)
        self._origin: tuple[float, float, float] | None = None

    def update(self, sip: MotorSIP) -> tuple[float, float, float, float, float]:
        x, y, th = self._odo.update(sip.xpos_raw, sip.ypos_raw, sip.thpos_raw)
        if self._origin is None:
            self._origin = (x, y, th)
        x0, y0, th0 = self._origin
        c, s = math.cos(th0), math.sin(th0)
        dx, dy = x - x0, y - y0
        p = self.params
        v, w = p.wheels_to_unicycle(sip.left_vel_mm_s, sip.right_vel_mm_s)
        if sip.rotvel_decideg_s is not None:
            w = p.rotvel_rad_s(sip.rotvel_decideg_s)
        return c * dx + s * dy, -s * dx + c * dy, th - th0, v, w


# --- replay against the emulator ---------------------------------------------------------------
EMULATOR_COLUMNS = ("t_s", "rec_x_m", "rec_y_m", "rec_theta_rad", "emu_x_m", "emu_y_m",
                    "emu_theta_rad", "dpos_m", "dtheta_rad", "rec_v_m_s", "emu_v_m_s",
                    "rec_omega_rad_s", "emu_omega_rad_s")  # fmt: skip


@dataclass(frozen=True)
class EmulatorReplay:
    """The comparison of a capture's SIPs with a fresh emulator's, SIP by SIP.

    ``columns`` maps :data:`EMULATOR_COLUMNS` to arrays (s, m, rad, m/s, rad/s); ``dpos_m``
    is the distance between the two poses and ``dtheta_rad`` the heading difference
    wrapped to (-pi, pi]. ``notes`` say what the replay had to assume.
    """

    dynamics: str
    columns: dict[str, NDArray[np.float64]]
    commands_sent: int
    sips_recorded: int
    sips_unreadable: int
    sips_unmatched: int
    notes: tuple[str, ...] = ()

    @property
    def compared(self) -> int:
        """How many SIPs were compared."""
        return int(self.columns["t_s"].size)

    def _stat(self, name: str) -> tuple[float, float, float]:
        d = np.abs(self.columns[name])
        if d.size == 0:
            return 0.0, 0.0, 0.0
        i = int(np.argmax(d))
        return float(np.sqrt(np.mean(d * d))), float(d[i]), float(self.columns["t_s"][i])

    @property
    def position(self) -> tuple[float, float, float]:
        """(RMS m, max m, t of the max s) of the position difference."""
        return self._stat("dpos_m")

    @property
    def heading(self) -> tuple[float, float, float]:
        """(RMS rad, max rad, t of the max s) of the heading difference."""
        return self._stat("dtheta_rad")

    @property
    def speed(self) -> tuple[float, float]:
        """RMS differences of v (m/s) and omega (rad/s)."""
        c = self.columns
        if c["t_s"].size == 0:
            return 0.0, 0.0
        dv = c["rec_v_m_s"] - c["emu_v_m_s"]
        dw = c["rec_omega_rad_s"] - c["emu_omega_rad_s"]
        return float(np.sqrt(np.mean(dv * dv))), float(np.sqrt(np.mean(dw * dw)))


def replay_against_emulator(
    records: Sequence[CaptureRecord],
    *,
    dynamics: str = "laser",
    subclass: str | None = None,
    cycle_s: float = _CYCLE_S,
) -> EmulatorReplay:
    """Re-send ``records``' client commands to a fresh emulator and compare the odometry.

    Each recorded SIP is matched with the emulator's SIP ``n`` cycles after the previous
    one, ``n = round(dt / cycle_s)`` from the recorded times (``cycle_s`` is the recorded
    CONFIG's SipCycle when the capture has one) (so SIPs lost on the way are
    skipped in time, not in count); the commands recorded between two SIPs are applied in
    the cycle between them, as the lockstep serve loop does. A capture that starts
    mid-session (no OPEN) opens the emulator with SYNC0-2, OPEN and, if the first SIP shows
    the motors on, ENABLE 1.

    Raises:
        ConfigError: an unknown dynamics preset or a bad TOML file.
        ReplayError: the capture holds no SIPs.
    """
    from p3dx.emulator import Emulator

    ident, cfg = identity_and_config(records)
    sub = subclass or (ident.subclass if ident is not None else None) or "p3dx-sh"
    cycle_ms = getattr(cfg, "sip_cycle_ms", None)
    if isinstance(cycle_ms, int) and 20 <= cycle_ms <= 255:  # the recorded robot's SipCycle
        cycle_s = cycle_ms / 1000.0
    emu = Emulator(dynamics=dynamics, subclass=sub, sip_cycle_ms=round(cycle_s * 1000.0))
    rec_track = _Track(params_for(sub))
    emu_track = _Track(emu.params)
    notes: list[str] = []
    rows: list[tuple[float, ...]] = []
    commands = recorded = unreadable = unmatched = 0
    prev_t: float | None = None
    ticked_since_open = False
    for rec in records:
        if rec.direction == "tx":
            was_open = emu.is_open
            emu.feed_packets(rec.raw)
            commands += 1
            if emu.is_open and not was_open:
                ticked_since_open = False
            continue
        raw = rec.raw
        if len(raw) < 4 or raw[:2] != b"\xfa\xfb" or raw[3] not in _SIP_TYPES:
            continue
        recorded += 1
        sip = decode_sip_record(rec)
        if not emu.is_open:
            if prev_t is None and sip is not None:
                for cmd in (Command.SYNC0, Command.SYNC1, Command.SYNC2):
                    emu.feed_packets(encode_command(cmd))
                emu.feed_packets(encode_command(Command.OPEN, 1))
                if sip.flags & 1:
                    emu.feed_packets(encode_command(Command.ENABLE, 1))
                notes.append(
                    "the capture starts mid-session: the emulator was opened (and "
                    "its motors enabled) to match the first SIP"
                )
                ticked_since_open = False
            else:
                unmatched += 1
                continue
        if not ticked_since_open:
            emu_raw = emu.tick()
            ticked_since_open = True
        else:
            n = 1 if prev_t is None else max(1, round((rec.t_s - prev_t) / cycle_s))
            emu_raw = b""
            for _ in range(n):
                emu.advance(emu.cycle_s)
                emu_raw = emu.tick()
        prev_t = rec.t_s
        if sip is None:
            unreadable += 1
            emu_sip = _first_sip(emu_raw)
            if emu_sip is not None:
                emu_track.update(emu_sip)  # keep the emulator's odometry in step
            continue
        emu_sip = _first_sip(emu_raw)
        if emu_sip is None:
            unmatched += 1
            continue
        rx, ry, rth, rv, rw = rec_track.update(sip)
        ex, ey, eth, ev, ew = emu_track.update(emu_sip)
        rows.append((rec.t_s, rx, ry, rth, ex, ey, eth, math.hypot(rx - ex, ry - ey),
                     wrap_angle(rth - eth), rv, ev, rw, ew))  # fmt: skip
    if recorded == 0:
        raise ReplayError("the capture holds no SIPs to compare")
    arr = np.array(rows, dtype=np.float64).reshape(len(rows), len(EMULATOR_COLUMNS))
    columns = {name: arr[:, i].copy() for i, name in enumerate(EMULATOR_COLUMNS)}
    if unmatched:
        notes.append(
            f"{unmatched} recorded SIPs had no emulator SIP to compare with "
            "(the emulator was not open)"
        )
    return EmulatorReplay(
        str(dynamics), columns, commands, recorded, unreadable, unmatched, tuple(notes)
    )


def _first_sip(raw: bytes) -> MotorSIP | None:
    """The SIP at the start of a tick's bytes (a SIP, then ENCODER/IO packets)."""
    if len(raw) < 4 or raw[:2] != b"\xfa\xfb":
        return None
    n = raw[2] + 3
    try:
        return decode_sip(raw[:n])
    except ProtocolError:
        return None


# --- offline controller replay -----------------------------------------------------------------
CONTROLLER_COLUMNS = ("t_s", "rec_u_ref_m_s", "off_u_ref_m_s", "rec_w_ref_rad_s",
                      "off_w_ref_rad_s", "rec_vel_mm_s", "off_vel_mm_s", "rec_rvel_deg_s",
                      "off_rvel_deg_s")  # fmt: skip


@dataclass(frozen=True)
class ControllerReplay:
    """Offline law versus the recorded run, cycle by cycle.

    ``row_diff`` is the largest absolute difference per log.csv column (all but latency)
    between the recorded rows and the offline ones; ``law_diff`` that of ``(u_ref m/s,
    w_ref rad/s)``; ``wire_diff`` that of the VEL (mm/s) and RVEL (deg/s) arguments sent,
    ``wire_cycles_differing`` how many cycles sent other commands. ``None`` = not compared.
    """

    source: str
    cycles: int
    columns: dict[str, NDArray[np.float64]]
    law_diff: tuple[float, float] | None
    wire_diff: tuple[int, int] | None
    wire_cycles_differing: int | None
    row_diff: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    @property
    def identical(self) -> bool:
        """True when every compared command (and row) is exactly the recorded one."""
        law = self.law_diff is None or self.law_diff == (0.0, 0.0)
        wire = self.wire_diff is None or self.wire_diff == (0, 0)
        rows = all(v == 0.0 for v in self.row_diff.values())
        return law and wire and rows


def _track_settings_from_summary(summary: Mapping[str, Any]) -> Any:
    """The :class:`tools.jobs.track.TrackSettings` a summary.json's settings describe.

    Raises:
        ReplayError: the summary lacks the law settings.
    """
    from tools.jobs.track import TrackSettings

    s = summary.get("settings")
    if not isinstance(s, Mapping) or not isinstance(s.get("controller"), str):
        raise ReplayError("summary.json has no p3dx track settings (controller, trajectory)")
    try:
        kw: dict[str, Any] = {
            "controller": s["controller"],
            "trajectory": str(s["trajectory"]),
            "duration_s": float(s["duration_s"]) if s.get("duration_s") is not None else None,
        }
        for key, name in (("a", "a_m"), ("tv_max", "tv_max_m_s"), ("rv_max", "rv_max_m_s"),
                          ("v_pos", "v_pos_m_s"), ("a1", "a1_1_s"), ("tanh_k", "tanh_k_1_s"),
                          ("tanh_l", "tanh_l_m_s"), ("stale_s", "stale_s")):  # fmt: skip
            if s.get(name) is not None:
                kw[key] = float(s[name])
        if s.get("eta_m") is not None:
            eta = [float(v) for v in s["eta_m"]]
            kw["eta"] = (eta[0], eta[1], eta[2])
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ReplayError(f"summary.json settings unusable: {type(exc).__name__}: {exc}") from None
    return TrackSettings(**kw)


def _control_cycles(
    records: Sequence[CaptureRecord],
) -> tuple[list[tuple[float, bytes, MotorSIP]], list[tuple[int, int, int] | None]]:
    """The session's SIPs (after OPEN) and, per SIP, the VEL/RVEL pair sent right after it.

    A pair is a VEL immediately followed by an RVEL before the next SIP (the loop's command;
    ENABLE and the keep-alives are not pairs). Returns ``(t, raw, sip)`` per SIP and
    ``(VEL mm/s, RVEL deg/s, packets after the SIP)`` or None per SIP.
    """
    sips: list[tuple[float, bytes, MotorSIP]] = []
    pairs: list[tuple[int, int, int] | None] = []
    opened = False
    pending: list[tuple[int, int | None]] = []  # commands since the last SIP: (cmd, value)

    def close_cycle() -> None:
        if not sips:
            return
        pair: tuple[int, int, int] | None = None
        for i in range(len(pending) - 1):
            (c1, v1), (c2, v2) = pending[i], pending[i + 1]
            if c1 == Command.VEL and c2 == Command.RVEL:
                pair = (int(v1 or 0), int(v2 or 0), i)
                break
        pairs.append(pair)

    for rec in records:
        if rec.direction == "tx":
            cmd = decode_command(rec.raw)
            if cmd.command == Command.OPEN and not opened:
                opened = True
            pending.append((cmd.command, cmd.value))
            continue
        sip = decode_sip_record(rec)
        if sip is None or not opened:
            continue
        close_cycle()
        pending = []
        sips.append((rec.t_s, rec.raw, sip))
    close_cycle()
    return sips, pairs


def _wire_args(sent: Sequence[tuple[int, bytes]], cycles: int) -> list[tuple[int, int] | None]:
    out: list[tuple[int, int] | None] = [None] * cycles
    by_cycle: dict[int, list[tuple[int, int | None]]] = {}
    for c, p in sent:
        d = decode_command(p)
        by_cycle.setdefault(c, []).append((d.command, d.value))
    for c, cmds in by_cycle.items():
        if not 0 <= c < cycles:
            continue
        for i in range(len(cmds) - 1):
            if cmds[i][0] == Command.VEL and cmds[i + 1][0] == Command.RVEL:
                out[c] = (int(cmds[i][1] or 0), int(cmds[i + 1][1] or 0))
                break
    return out


def replay_controller(
    run_dir: str | Path, *, capture: LoadedCapture | None = None
) -> ControllerReplay:
    """Re-run the law of ``run_dir`` offline on its recorded SIPs; compare the commands.

    Uses summary.json's settings (the law and trajectory, as ``p3dx track`` built them),
    the SIPs of ``capture.jsonl`` (or of ``capture``, e.g. the usable part of a damaged one)
    through :class:`p3dx.Robot`'s own conversion, and log.csv's times and rows (exact:
    floats are logged with ``repr``). Without a capture the poses come from log.csv; without
    a log.csv the loop's cycles are the SIPs followed by a VEL/RVEL pair, timed by the
    capture (rounded to 1 µs there).

    Raises:
        ReplayError: no summary.json, neither log.csv nor capture.jsonl, or files that do
            not belong together.
    """
    from controller.loop import CycleRow
    from p3dx.robot import Robot
    from tools.jobs.track import prepare

    rd = Path(run_dir)
    try:
        summary = runfolder.read_summary(rd)
    except runfolder.RunFolderError as exc:
        raise ReplayError(str(exc)) from None
    if summary is None:
        raise ReplayError(f"{rd}: no summary.json (give a p3dx track run directory)")
    settings = _track_settings_from_summary(summary)
    try:
        plan = prepare(settings)
    except P3dxError as exc:
        raise ReplayError(f"summary.json settings: {exc}") from None
    log_cols: dict[str, NDArray[np.float64]] | None = None
    if (rd / runfolder.LOG_NAME).exists():
        try:
            log_cols = dict(runfolder.read_log(rd / runfolder.LOG_NAME).columns)
        except (runfolder.LogFormatError, OSError) as exc:
            raise ReplayError(str(exc)) from None
    if capture is None and (rd / runfolder.CAPTURE_NAME).exists():
        capture = load_capture(rd / runfolder.CAPTURE_NAME)
    if log_cols is None and capture is None:
        raise ReplayError(f"{rd}: neither log.csv nor capture.jsonl to replay")
    notes: list[str] = []
    if capture is not None and capture.problem:
        notes.append(f"only the capture before line {capture.problem_line} was used")

    offline_rows: list[CycleRow] = []
    if capture is not None:
        sips, pairs = _control_cycles(capture.records)
        control = [i for i, p in enumerate(pairs) if p is not None]
        if log_cols is not None:
            n_log = int(log_cols["t_s"].size)
            if len(control) < n_log:
                notes.append(f"the capture covers {len(control)} of the {n_log} logged cycles")
            control = control[:n_log]
            t0 = sips[control[0]][0] if control else 0.0
            for k, i in enumerate(control):
                if abs((sips[i][0] - t0) - log_cols["t_s"][k]) > 1e-3:
                    raise ReplayError(
                        f"capture and log.csv do not line up at cycle {k} (capture "
                        f"t={sips[i][0] - t0:.3f} s, log t={log_cols['t_s'][k]:.3f} s)"
                    )
            times = [float(log_cols["t_s"][k]) for k in range(len(control))]
        else:
            t0 = sips[control[0]][0] if control else 0.0
            control = [i for i in control if sips[i][0] - t0 < plan.duration_s - 1e-9]
            times = [sips[i][0] - t0 for i in control]
            notes.append("no log.csv: cycles taken from the capture (times rounded to 1 µs)")
        # Exact reference times: the loop's t = t_s - t_s(first) with t_s(first) = 0.0.
        timed = list(sips)
        for k, i in enumerate(control):
            timed[i] = (times[k], sips[i][1], sips[i][2])
        ident, cfg = identity_and_config(capture.records)
        client = RecordedClient(
            str(capture.path), timed, control, ident, cfg, end_t_s=_end_time(times, plan)
        )
        robot = Robot(cast(Any, client))
        plan.loop(robot, stale_s=settings.stale_s, on_cycle=offline_rows.append).run()
        offline_wire = _wire_args(client.sent, len(control))
        recorded_wire = [(p[0], p[1]) if (p := pairs[i]) is not None else None
                         for i in control]  # fmt: skip
    else:
        assert log_cols is not None
        offline_rows = _replay_from_log(log_cols, plan, settings)
        offline_wire = recorded_wire = []
        notes.append("no capture.jsonl: poses from log.csv; wire commands not compared")

    n = len(offline_rows)
    if n == 0:
        raise ReplayError(f"{rd}: no control cycles to replay")
    off = np.array(offline_rows, dtype=np.float64)
    fields = CycleRow._fields
    cols: dict[str, NDArray[np.float64]] = {"t_s": off[:, fields.index("t_s")]}
    law_diff: tuple[float, float] | None = None
    row_diff: dict[str, float] = {}
    nan = np.full(n, np.nan)
    if log_cols is not None:
        m = min(n, int(log_cols["t_s"].size))
        if m < n:
            notes.append(f"{n - m} offline cycles beyond the log were not compared")
        for name in fields:
            if name == "latency_ms" or name not in log_cols:
                continue
            d = np.abs(off[:m, fields.index(name)] - log_cols[name][:m])
            row_diff[name] = float(np.max(d)) if m else 0.0
        law_diff = (row_diff.get("u_ref_m_s", 0.0), row_diff.get("w_ref_rad_s", 0.0))
        cols["rec_u_ref_m_s"] = np.concatenate((log_cols["u_ref_m_s"][:m], nan[m:]))
        cols["rec_w_ref_rad_s"] = np.concatenate((log_cols["w_ref_rad_s"][:m], nan[m:]))
    else:
        cols["rec_u_ref_m_s"] = cols["rec_w_ref_rad_s"] = nan
    cols["off_u_ref_m_s"] = off[:, fields.index("u_ref_m_s")]
    cols["off_w_ref_rad_s"] = off[:, fields.index("w_ref_rad_s")]
    wire_diff: tuple[int, int] | None = None
    differing: int | None = None
    rv, ov = np.full(n, np.nan), np.full(n, np.nan)
    rr, orr = np.full(n, np.nan), np.full(n, np.nan)
    if recorded_wire:
        dv = dr = 0
        differing = 0
        for k in range(min(n, len(recorded_wire))):
            rec_w, off_w = recorded_wire[k], offline_wire[k]
            if rec_w is not None:
                rv[k], rr[k] = rec_w
            if off_w is not None:
                ov[k], orr[k] = off_w
            if rec_w is None or off_w is None:
                differing += int(rec_w != off_w)
                continue
            dv, dr = max(dv, abs(rec_w[0] - off_w[0])), max(dr, abs(rec_w[1] - off_w[1]))
            differing += int(rec_w != off_w)
        wire_diff = (dv, dr)
    cols["rec_vel_mm_s"], cols["off_vel_mm_s"] = rv, ov
    cols["rec_rvel_deg_s"], cols["off_rvel_deg_s"] = rr, orr
    source = "capture.jsonl SIPs" if capture is not None else "log.csv poses"
    ordered = {name: cols[name] for name in CONTROLLER_COLUMNS}
    return ControllerReplay(
        source, n, ordered, law_diff, wire_diff, differing, row_diff, tuple(notes)
    )


def _end_time(times: Sequence[float], plan: Any) -> float:
    """When the offline loop sees its last state: the run's end, one cycle after the last
    replayed one at the earliest, so the loop completes as on the run (not a stale-SIP stop,
    which a later time would be by the robot's clock)."""
    duration_s: float = plan.duration_s
    return max(duration_s, (times[-1] if times else 0.0) + _CYCLE_S)


class _LogPort:
    """A :class:`controller.loop.RobotPort` that plays log.csv's states back to the loop."""

    def __init__(self, cols: Mapping[str, NDArray[np.float64]], end_t_s: float) -> None:
        self._c = cols
        self._end_t_s = end_t_s
        self._k = -1
        self._n = int(cols["t_s"].size)

    def wait_sip(self, timeout_s: float, /) -> Any:
        self._k += 1
        c, k = self._c, self._k
        if k >= self._n:  # past the log: a state after the run's end, so the loop completes
            k = self._n - 1
            return _LogState(
                self._end_t_s,
                float(c["x_m"][k]),
                float(c["y_m"][k]),
                float(c["psi_rad"][k]),
                0.0,
                0.0,
                float(c["battery_v"][k]),
            )
        return _LogState(float(c["t_s"][k]), float(c["x_m"][k]), float(c["y_m"][k]),
                         float(c["psi_rad"][k]), float(c["u_meas_m_s"][k]),
                         float(c["w_meas_rad_s"][k]), float(c["battery_v"][k]))  # fmt: skip

    def set_velocity(self, v_m_s: float, omega_rad_s: float, /) -> tuple[float, float]:
        c, k = self._c, min(self._k, self._n - 1)
        return float(c["u_cmd_m_s"][k]), float(c["w_cmd_rad_s"][k])

    def stop(self) -> None:
        return None


@dataclass(frozen=True)
class _LogState:
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float
    battery_v: float
    motors_enabled: bool = True
    estop: bool = False


def _replay_from_log(
    cols: Mapping[str, NDArray[np.float64]], plan: Any, settings: Any
) -> list[Any]:
    from controller.loop import CycleRow

    rows: list[CycleRow] = []
    port = _LogPort(cols, _end_time([float(t) for t in cols["t_s"]], plan))
    plan.loop(port, stale_s=settings.stale_s, on_cycle=rows.append).run()
    return rows


# --- the jobs: load, compare, write ------------------------------------------------------------
@dataclass(frozen=True)
class ReplayRun:
    """What a replay job produced: the comparison, the files it wrote, what it assumed.

    ``problem`` names the damage of a damaged capture (only the part before it was replayed;
    the CLI then exits 1); ``dynamics_from`` says where the emulator's dynamics came from
    (``given``, ``the capture's``, ``default``); ``plot_note`` why no figure was drawn.
    """

    source: Path
    comparison: EmulatorReplay | ControllerReplay
    csv_path: Path
    plot_path: Path | None = None
    plot_note: str | None = None
    dynamics: str | None = None
    dynamics_from: str | None = None
    problem: str | None = None


def write_columns(path: Path, columns: Mapping[str, NDArray[np.float64]]) -> None:
    """A comparison's columns as CSV (floats by ``repr``, NaN as an empty cell)."""
    import csv

    names = list(columns)
    n = len(next(iter(columns.values()))) if columns else 0
    with open(path, "w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        for i in range(n):
            w.writerow("" if math.isnan(v := float(columns[k][i])) else repr(v) for k in names)


def _stem(dynamics: str) -> str:
    name = Path(dynamics).stem if dynamics.lower().endswith(".toml") else dynamics
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in name)


def run_replay_emulator(
    path: str | Path,
    *,
    dynamics: str | None = None,
    out: str | Path | None = None,
    plot: bool = True,
) -> ReplayRun:
    """Replay a capture (or a run folder's) against a fresh emulator; write the comparison.

    ``dynamics`` default to the ones the capture's header names, else ``laser``. Writes
    ``replay-emulator-<dynamics>.csv`` (and ``.png`` with the [plot] extra and ``plot``)
    into ``out`` (default: next to the capture).

    Raises:
        ConfigError: an unknown dynamics preset or a bad TOML file.
        ReplayError: nothing to replay (names the damage of a damaged capture).
        OSError: the files cannot be written.
    """
    loaded = load_capture(path)
    recorded = recorded_dynamics(loaded.settings)
    chosen = dynamics or recorded or "laser"
    where = "given" if dynamics else ("the capture's" if recorded else "default")
    try:
        result = replay_against_emulator(loaded.records, dynamics=chosen)
    except ReplayError as exc:
        if loaded.problem is None:
            raise
        raise ReplayError(f"{loaded.problem}; nothing before that line to replay ({exc})") from None
    folder = Path(out) if out else loaded.path.parent
    folder.mkdir(parents=True, exist_ok=True)
    csv_path = folder / f"replay-emulator-{_stem(chosen)}.csv"
    write_columns(csv_path, result.columns)
    png: Path | None = None
    note: str | None = None
    if plot:
        from tools.jobs import plot as figures

        if figures.have_matplotlib():
            png = figures.plot_replay(
                result.columns, csv_path.with_suffix(".png"),
                title=f"{loaded.path.parent.name}/{loaded.path.name} against the emulator "
                      f"(dynamics {chosen})")  # fmt: skip
        else:
            note = f"no plot: matplotlib is not installed ({figures.INSTALL_HINT})"
    return ReplayRun(loaded.path, result, csv_path, png, note, chosen, where, loaded.problem)


def run_replay_controller(path: str | Path, *, out: str | Path | None = None) -> ReplayRun:
    """Re-run a run folder's law offline on its recorded SIPs; write ``replay-controller.csv``
    into ``out`` (default: the run folder).

    Raises:
        ReplayError: see :func:`replay_controller` (names the damage of a damaged capture).
        OSError: the file cannot be written.
    """
    rd = Path(path)
    if rd.is_file():
        rd = rd.parent
    cap_path = rd / runfolder.CAPTURE_NAME
    loaded = load_capture(cap_path) if cap_path.exists() else None
    try:
        result = replay_controller(rd, capture=loaded)
    except ReplayError as exc:
        if loaded is None or loaded.problem is None:
            raise
        raise ReplayError(f"{loaded.problem}; nothing before that line to replay ({exc})") from None
    folder = Path(out) if out else rd
    folder.mkdir(parents=True, exist_ok=True)
    csv_path = folder / "replay-controller.csv"
    write_columns(csv_path, result.columns)
    return ReplayRun(rd, result, csv_path, problem=loaded.problem if loaded else None)


__all__ = [
    "CONTROLLER_COLUMNS",
    "EMULATOR_COLUMNS",
    "ControllerReplay",
    "EmulatorReplay",
    "ReplayError",
    "ReplayRun",
    "load_capture",
    "replay_against_emulator",
    "replay_controller",
    "run_replay_controller",
    "run_replay_emulator",
    "write_columns",
]
