"""Side by side: what each p3dx client path costs against one exact 100 ms robot on a pty.

A fake robot (a small C program compiled here with ``cc`` when there is one, else the same
logic in Python) opens a pty, answers the ARCOS handshake (SYNC0/1/2, OPEN, CONFIG, ENABLE,
HOSTBAUD is accepted and ignored: a pty has no line rate), then streams SIPs on an absolute
100.000 ms timer, each written in one ``write``. Every SIP carries a sequence code in its
COMPASS byte (1..250), and the robot stamps, on ``CLOCK_MONOTONIC``, the moment each SIP's
``write`` returned and the moment each VEL was read back. So the latency below is robot-side
(SIP written -> VEL read: both kernel hand-offs and the client's wake-up included), and a
command computed from an older SIP is told apart:

* ``listener``: an :class:`~p3dx.client.ArcosClient` listener that answers each SIP on the
  reader thread with VEL <code> + RVEL 0;
* ``robot``: the Robot API, ``wait_sip`` -> ``set_velocity(<code> mm/s, 0)`` on the main
  thread;
* ``floor``: no p3dx on the path: raw ``select``/``os.read``/``os.write`` on the pty, the
  VEL looked up by the SIP's sequence byte. What any Python client costs on this machine:
  the floor the other three are judged against;
* ``track``: ``python -m tools track --port PTY`` (the fuzzy eight); its VEL is the
  controller's, so a command is attributed to the latest SIP before it (same-cycle = one
  arrived before the next SIP).

Each client runs as its own process; over a steady window (after connect and enable) the
bench reads ``/proc/PID/task/*/schedstat`` (CPU ns) and ``/proc/PID/task/*/status``
(voluntary context switches = wake-ups) for all of its threads.

    python bench/side_by_side.py                        # 30 s per client, 1 round
    python bench/side_by_side.py --seconds 60 --rounds 3
    python bench/side_by_side.py --clients listener,robot --python-robot
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import select
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

_HERE = Path(__file__).resolve().parent
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from p3dx.emulator.server import Emulator  # noqa: E402
from p3dx.protocol import (  # noqa: E402
    Flags,
    Identity,
    MotorSIP,
    encode_config,
    encode_identity,
    encode_sip,
)

CYCLE_NS = 100_000_000
CLIENTS = ("floor", "listener", "robot", "track")

_C_ROBOT = r"""
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/timerfd.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

static unsigned char ident[256], config[256], sip_off[256], sip_on[256];
static int ident_n, config_n, sip_n, compass_at;

static int unhex(const char *s, unsigned char *out) {
    int n = 0;
    while (s[0] && s[1]) { unsigned v; sscanf(s, "%2x", &v); out[n++] = (unsigned char)v; s += 2; }
    return n;
}
static long long now_ns(void) {
    struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}
static void fix_checksum(unsigned char *p, int n) {
    int body = n - 5, i; unsigned sum = 0;
    const unsigned char *b = p + 3;
    for (i = 0; i + 1 < body; i += 2) sum = (sum + ((b[i] << 8) | b[i + 1])) & 0xFFFF;
    if (body & 1) sum ^= b[body - 1];
    p[n - 2] = (unsigned char)(sum >> 8); p[n - 1] = (unsigned char)(sum & 0xFF);
}
static void put(int fd, const unsigned char *p, int n) {
    while (n > 0) {
        ssize_t w = write(fd, p, n);
        if (w < 0) { if (errno == EINTR) continue; return; }
        p += w; n -= w;
    }
}

int main(int argc, char **argv) {
    if (argc != 7) { fprintf(stderr, "usage\n"); return 2; }
    FILE *ev = fopen(argv[1], "w");
    ident_n = unhex(argv[2], ident); config_n = unhex(argv[3], config);
    sip_n = unhex(argv[4], sip_off); unhex(argv[5], sip_on); compass_at = atoi(argv[6]);
    int m = posix_openpt(O_RDWR | O_NOCTTY);
    if (m < 0 || grantpt(m) || unlockpt(m)) { perror("pty"); return 1; }
    char *name = ptsname(m);
    int s = open(name, O_RDWR | O_NOCTTY);   /* held open: no EIO on the master meanwhile */
    struct termios t; tcgetattr(s, &t); cfmakeraw(&t); tcsetattr(s, TCSANOW, &t);
    printf("%s\n", name); fflush(stdout);
    int tfd = timerfd_create(CLOCK_MONOTONIC, 0);
    unsigned char buf[4096]; int have = 0, opened = 0, motors = 0; long seq = 0;
    struct pollfd pf[2] = {{m, POLLIN, 0}, {tfd, POLLIN, 0}};
    for (;;) {
        if (poll(pf, 2, -1) < 0) { if (errno == EINTR) continue; break; }
        if (pf[1].revents & POLLIN) {
            uint64_t x; if (read(tfd, &x, 8) != 8) continue;
            unsigned char *p = motors ? sip_on : sip_off;
            seq++;
            p[compass_at] = (unsigned char)(seq % 250 + 1);
            fix_checksum(p, sip_n);
            put(m, p, sip_n);
            fprintf(ev, "S %ld %lld\n", seq, now_ns());
        }
        if (pf[0].revents & (POLLIN | POLLHUP | POLLERR)) {
            ssize_t r = read(m, buf + have, sizeof buf - have);
            long long t_rx = now_ns();
            if (r <= 0) { if (r < 0 && (errno == EINTR || errno == EAGAIN)) continue; break; }
            have += (int)r;
            int i = 0;
            while (have - i >= 6) {
                if (buf[i] != 0xFA || buf[i + 1] != 0xFB) { i++; continue; }
                int n = buf[i + 2] + 3;
                if (n < 6) { i++; continue; }
                if (have - i < n) break;
                unsigned char *p = buf + i; int cmd = p[3], arg = n > 6;
                int val = 0;
                if (n >= 9) { val = p[5] | (p[6] << 8); if (p[4] == 0x1B) val = -val; }
                if (!opened) {
                    if ((cmd == 0 || cmd == 1) && !arg) {
                        unsigned char e[6] = {0xFA, 0xFB, 3, cmd, 0, cmd}; put(m, e, 6);
                    }
                    else if (cmd == 2 && !arg) put(m, ident, ident_n);
                    else if (cmd == 1) {
                        struct itimerspec its = {{0, 100000000}, {0, 2000000}};
                        timerfd_settime(tfd, 0, &its, NULL);
                        opened = 1; printf("OPEN\n"); fflush(stdout);
                    }
                } else {
                    if (cmd == 2) {
                        fprintf(ev, "C %lld\n", t_rx); fclose(ev);
                        printf("CLOSE\n"); fflush(stdout); return 0;
                    }
                    if (cmd == 18) put(m, config, config_n);
                    else if (cmd == 4) motors = val != 0;
                    else if (cmd == 11) fprintf(ev, "V %lld %d\n", t_rx, val);
                    else if (cmd == 0) fprintf(ev, "P %lld\n", t_rx);
                }
                i += n;
            }
            memmove(buf, buf + i, have - i); have -= i;
        }
    }
    fclose(ev);
    return 0;
}
"""


def _py_robot(argv: list[str]) -> int:
    """The C robot's logic in Python (no compiler): same wire, same event file."""
    events, ident, config, sip_off, sip_on, compass_at = argv
    ident_b, config_b = bytes.fromhex(ident), bytes.fromhex(config)
    sips = [bytearray.fromhex(sip_off), bytearray.fromhex(sip_on)]
    at = int(compass_at)
    master, slave = os.openpty()
    import tty

    tty.setraw(slave)
    print(os.ttyname(slave), flush=True)
    ev = open(events, "w")  # noqa: SIM115
    buf = bytearray()
    opened = motors = False
    seq = 0
    due: int | None = None
    while True:
        timeout = None if due is None else max(0.0, (due - time.monotonic_ns()) / 1e9)
        ready, _, _ = select.select([master], [], [], timeout)
        if due is not None and time.monotonic_ns() >= due:
            seq += 1
            p = sips[motors]
            p[at] = seq % 250 + 1
            body = p[3:-2]
            even = len(body) & ~1
            cs = ((sum(body[0:even:2]) << 8) + sum(body[1:even:2])) & 0xFFFF
            if len(body) & 1:
                cs ^= body[-1]
            p[-2], p[-1] = cs >> 8, cs & 0xFF
            os.write(master, bytes(p))
            ev.write(f"S {seq} {time.monotonic_ns()}\n")
            due += CYCLE_NS
        if not ready:
            continue
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        t_rx = time.monotonic_ns()
        buf += chunk
        while len(buf) >= 6:
            if buf[0] != 0xFA or buf[1] != 0xFB:
                del buf[0]
                continue
            n = buf[2] + 3
            if n < 6:
                del buf[0]
                continue
            if len(buf) < n:
                break
            p, buf = bytes(buf[:n]), buf[n:]
            cmd, arg = p[3], n > 6
            val = 0
            if n >= 9:
                val = p[5] | (p[6] << 8)
                val = -val if p[4] == 0x1B else val
            if not opened:
                if cmd in (0, 1) and not arg:
                    os.write(master, bytes((0xFA, 0xFB, 3, cmd, 0, cmd)))
                elif cmd == 2 and not arg:
                    os.write(master, ident_b)
                elif cmd == 1:
                    opened = True
                    due = time.monotonic_ns() + 2_000_000
                    print("OPEN", flush=True)
            elif cmd == 2:
                ev.write(f"C {t_rx}\n")
                ev.close()
                print("CLOSE", flush=True)
                return 0
            elif cmd == 18:
                os.write(master, config_b)
            elif cmd == 4:
                motors = val != 0
            elif cmd == 11:
                ev.write(f"V {t_rx} {val}\n")
            elif cmd == 0:
                ev.write(f"P {t_rx}\n")
    ev.close()
    return 0


_LISTENER = """
import sys, time
from p3dx.client import ArcosClient, ConnectSettings
from p3dx.errors import P3dxError
from p3dx.protocol import Command, encode_command
from p3dx.transport import open_transport
url, seconds = sys.argv[1], float(sys.argv[2])
c = ArcosClient(open_transport(url, baud=9600))
c.connect(ConnectSettings(switch_baud=38400))
c.send(Command.ENABLE, 1)
rvel0 = encode_command(Command.RVEL, 0)
def on_sip(t, raw, sip):
    if sip is not None and c.is_open:
        try:
            c.send_raw(encode_command(Command.VEL, sip.compass_raw), rvel0)
        except P3dxError:  # closing
            pass
c.add_listener((0x32, 0x33), on_sip)
time.sleep(seconds)
c.close()
"""

_FLOOR = """
import os, select, sys, time, tty
from p3dx.protocol import Command, encode_command
url, seconds, at = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
fd = os.open(url, os.O_RDWR | os.O_NOCTTY)
tty.setraw(fd)
for c in (Command.SYNC0, Command.SYNC1, Command.SYNC2):
    os.write(fd, encode_command(c))
    if select.select([fd], [], [], 1.0)[0]:
        time.sleep(0.02)
        os.read(fd, 4096)
os.write(fd, encode_command(Command.OPEN, 0))
os.write(fd, encode_command(Command.ENABLE, 1))
rvel0 = encode_command(Command.RVEL, 0)
vels = [encode_command(Command.VEL, i) + rvel0 for i in range(256)]
end = time.monotonic() + seconds
while time.monotonic() < end:
    if not select.select([fd], [], [], 0.5)[0]:
        continue
    b = os.read(fd, 4096)
    if len(b) > at and b[3] in (0x32, 0x33):
        os.write(fd, vels[b[at]])
os.write(fd, encode_command(Command.CLOSE))
"""

_ROBOT = """
import math, sys, time
import p3dx
url, seconds = sys.argv[1], float(sys.argv[2])
with p3dx.connect(url) as r:
    r.enable_motors()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        st = r.wait_sip(1.0)
        c = st.compass_rad
        code = round(math.degrees(c) / 2.0) if c is not None else 0
        r.set_velocity(code / 1000.0, 0.0)
"""


def _robot_args() -> tuple[list[str], int]:
    """Hex arguments for the fake robot: identity, CONFIG, SIP (motors off/on), COMPASS offset."""
    emu = Emulator()
    ident = encode_identity(Identity(emu.name, emu.params.robot_class, emu.subclass))
    config = encode_config(emu.config_packet())
    base = dict(
        xpos_raw=0,
        ypos_raw=0,
        thpos_raw=0,
        battery_decivolts=130,
        compass_raw=1,
        grip_state=0,
        anport=0,
        analog=0,
        digin=0,
        digout=0,
        battery_x10_decivolts=130,
        charge_state=0,
        rotvel_decideg_s=0,
        fault_flags=0,
        latvel_mm_s=0,
        temperature_c=25,
        state_of_charge=90,
        sonar=tuple((i, 5000) for i in range(16)),
    )
    off = encode_sip(MotorSIP(**base))  # type: ignore[arg-type]
    on = encode_sip(MotorSIP(**{**base, "flags": int(Flags.MOTORS_ENABLED)}))  # type: ignore[arg-type]
    probe = encode_sip(MotorSIP(**{**base, "compass_raw": 2}))  # type: ignore[arg-type]
    at = next(i for i in range(3, len(off) - 2) if off[i] != probe[i])
    return [ident.hex(), config.hex(), off.hex(), on.hex(), str(at)], len(off)


def _build_robot(tmp: Path, force_python: bool) -> tuple[list[str], str]:
    """The command that runs the fake robot, and what it is ("C" or "Python")."""
    cc = None if force_python else shutil.which("cc") or shutil.which("gcc")
    if cc is not None:
        src, exe = tmp / "robot.c", tmp / "robot"
        src.write_text(_C_ROBOT)
        r = subprocess.run([cc, "-O2", "-o", str(exe), str(src)], capture_output=True, text=True)
        if r.returncode == 0:
            return [str(exe)], "C"
        print(f"cc failed, using the Python robot:\n{r.stderr}", file=sys.stderr)
    return [sys.executable, str(Path(__file__).resolve()), "--robot-fallback"], "Python"


def _readline(stream: Any, timeout_s: float) -> str:
    """One line from a child's stdout, or "" when none comes within ``timeout_s``."""
    ready, _, _ = select.select([stream], [], [], timeout_s)
    return stream.readline().strip() if ready else ""


def _proc_sample(pid: int) -> tuple[int, int, int]:
    """(CPU ns, voluntary switches, involuntary switches) summed over the process's threads."""
    cpu = vol = inv = 0
    base = Path(f"/proc/{pid}/task")
    for task in base.iterdir():
        try:
            cpu += int((task / "schedstat").read_text().split()[0])
            for line in (task / "status").read_text().splitlines():
                if line.startswith("voluntary_ctxt_switches"):
                    vol += int(line.split()[1])
                elif line.startswith("nonvoluntary_ctxt_switches"):
                    inv += int(line.split()[1])
        except (OSError, ValueError, IndexError):
            continue
    return cpu, vol, inv


@dataclass
class Result:
    client: str
    cycles: int
    p50_ms: float
    p99_ms: float
    same_cycle_pct: float
    older_pct: float
    cpu_pct: float
    wakeups_s: float
    invol_s: float
    period_p99_dev_ms: float


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return math.nan
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


def _analyse(
    events: Path, t_a: int, t_b: int, coded: bool
) -> tuple[list[float], int, int, int, float]:
    """(latencies ms, cycles, same-cycle count, older-SIP count, robot period p99 |dev| ms)."""
    sips: list[tuple[int, int]] = []
    vels: list[tuple[int, int]] = []
    for line in events.read_text().splitlines():
        f = line.split()
        if f[0] == "S":
            sips.append((int(f[1]), int(f[2])))
        elif f[0] == "V":
            vels.append((int(f[1]), int(f[2])))
    lat: list[float] = []
    cycles = same = older = 0
    vi = 0
    for k in range(len(sips) - 1):
        seq, t0 = sips[k]
        t1 = sips[k + 1][1]
        if t0 < t_a or t1 > t_b:
            continue
        cycles += 1
        while vi < len(vels) and vels[vi][0] < t0:
            vi += 1
        j = vi
        found = False
        while j < len(vels) and vels[j][0] < t1:
            t, val = vels[j]
            if not coded or val == seq % 250 + 1:
                lat.append((t - t0) / 1e6)
                found = True
                break
            if val == (seq - 1) % 250 + 1:
                older += 1
            j += 1
        same += found
    periods = [
        (b[1] - a[1] - CYCLE_NS) / 1e6
        for a, b in itertools.pairwise(sips)
        if t_a <= a[1] and b[1] <= t_b
    ]
    dev = _pct([abs(p) for p in periods], 0.99)
    return lat, cycles, same, older, dev


def _run_one(
    client: str,
    robot_cmd: list[str],
    robot_args: list[str],
    seconds: float,
    tmp: Path,
    settle_s: float,
) -> Result:
    events = tmp / f"events-{client}.txt"
    robot = subprocess.Popen(
        [*robot_cmd, str(events), *robot_args], stdout=subprocess.PIPE, text=True
    )
    proc: subprocess.Popen[str] | None = None
    try:
        assert robot.stdout is not None
        pty = robot.stdout.readline().strip()
        env = {**os.environ, "PYTHONPATH": str(_ROOT)}
        total = seconds + settle_s + 2.0
        if client == "floor":
            cmd = [sys.executable, "-c", _FLOOR, pty, str(total), robot_args[-1]]
        elif client == "listener":
            cmd = [sys.executable, "-c", _LISTENER, pty, str(total)]
        elif client == "robot":
            cmd = [sys.executable, "-c", _ROBOT, pty, str(total)]
        else:
            out = Path(tempfile.mkdtemp(prefix="track-", dir=tmp)) / "run"
            cmd = [
                sys.executable,
                "-m",
                "tools",
                "track",
                "--port",
                pty,
                "--duration",
                str(total),
                "--out",
                str(out),
            ]
        proc = subprocess.Popen(cmd, env=env, cwd=str(_ROOT), stdout=subprocess.DEVNULL)
        line = _readline(robot.stdout, 30.0)
        if line != "OPEN":
            raise RuntimeError(f"{client}: the robot saw no OPEN ({line!r})")
        time.sleep(settle_s)
        t_a = time.monotonic_ns()
        s_a = _proc_sample(proc.pid)
        time.sleep(seconds)
        s_b = _proc_sample(proc.pid)
        t_b = time.monotonic_ns()
        proc.wait(timeout=60)
        robot.wait(timeout=10)
    finally:
        for p in (proc, robot):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    wall = (t_b - t_a) / 1e9
    lat, cycles, same, older, dev = _analyse(events, t_a, t_b, coded=client != "track")
    return Result(
        client,
        cycles,
        _pct(lat, 0.5),
        _pct(lat, 0.99),
        100.0 * same / max(1, cycles),
        100.0 * older / max(1, cycles),
        100.0 * (s_b[0] - s_a[0]) / 1e9 / wall,
        (s_b[1] - s_a[1]) / wall,
        (s_b[2] - s_a[2]) / wall,
        dev,
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--robot-fallback"]:
        return _py_robot(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="measured window per client")
    ap.add_argument("--rounds", type=int, default=1, help="rounds (medians are reported)")
    ap.add_argument(
        "--clients", default=",".join(CLIENTS), help="comma list of " + ", ".join(CLIENTS)
    )
    ap.add_argument("--settle", type=float, default=2.5, help="s after OPEN before measuring")
    ap.add_argument("--python-robot", action="store_true", help="use the Python fake robot")
    args = ap.parse_args(argv)
    clients = [c.strip() for c in args.clients.split(",") if c.strip()]
    bad = [c for c in clients if c not in CLIENTS]
    if bad or not args.seconds > 0 or args.rounds < 1:
        ap.error(f"bad --clients {bad}" if bad else "--seconds > 0 and --rounds >= 1")
    with tempfile.TemporaryDirectory(prefix="p3dx-sbs-") as tmp_s:
        tmp = Path(tmp_s)
        robot_cmd, kind = _build_robot(tmp, args.python_robot)
        robot_args, sip_len = _robot_args()
        load0 = os.getloadavg()
        print(
            f"side_by_side: {kind} fake robot on a pty, {sip_len}-byte SIPs every 100 ms, "
            f"{args.rounds} x {args.seconds:g} s per client; python "
            f"{sys.version.split()[0]}, {os.cpu_count()} CPUs, load average "
            f"{load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}"
        )
        results: dict[str, list[Result]] = {c: [] for c in clients}
        for _ in range(args.rounds):
            for c in clients:
                results[c].append(
                    _run_one(c, robot_cmd, robot_args, args.seconds, tmp, args.settle)
                )
        load1 = os.getloadavg()
    hdr = (
        f"{'client':<9} {'cycles':>6} {'p50 ms':>7} {'p99 ms':>7} {'same %':>7} "
        f"{'older %':>7} {'CPU %':>6} {'wake/s':>7} {'invol/s':>7} {'robot p99 dev ms':>16}"
    )
    print(hdr)
    for c, rs in results.items():

        def med(name: str, rs: list[Result] = rs) -> float:
            return statistics.median(getattr(r, name) for r in rs)

        print(
            f"{c:<9} {round(med('cycles')):>6} {med('p50_ms'):>7.3f} {med('p99_ms'):>7.3f} "
            f"{med('same_cycle_pct'):>7.1f} {med('older_pct'):>7.1f} {med('cpu_pct'):>6.2f} "
            f"{med('wakeups_s'):>7.1f} {med('invol_s'):>7.1f} {med('period_p99_dev_ms'):>16.3f}"
        )
    print(
        "latency: SIP write() returned -> VEL read, robot side; same % = answered from "
        "that SIP before the next one (track: by timing); CPU % of one core and wake-ups "
        "(voluntary context switches) over all the client's threads"
    )
    print(f"load average at the end: {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
