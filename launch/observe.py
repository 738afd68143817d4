#!/usr/bin/env python3
"""Watch a running deployment from outside, with iceoryx2's own Python client.

    launch/observe.py RUN_DIR [--every K] [--lines L] [--wait-s S] [--idle-s S]

Attaches to the deployment writing into RUN_DIR through the iceoryx2 config that
`deploy.sh` leaves there (RUN_DIR/iceoryx2.toml, its prefix), subscribes to the
observation, action and delivery services as one more subscriber (the services leave
room for 4 observers, protocol::services::OBSERVERS) and prints, for instance 0 of every
K-th step it saw complete: the 3-bit priority level each agent sent, the frames the
arbiter delivered (sender -> receivers, with the round they were sent in), the links
lost among them, and the shared reward. It never publishes, so it cannot disturb the run;
if it falls behind, iceoryx2 drops its oldest samples (it then skips those steps).

Needs the PyPI package `iceoryx2` 0.10 (launch/setup.sh installs it into .venv).
Exit codes: 0 done (L lines printed, or the deployment ended: no sample for --idle-s),
2 bad arguments or no deployment in RUN_DIR within --wait-s, 6 an iceoryx2 failure.
"""

import argparse
import ctypes
import os
import sys
import time
import tomllib

import iceoryx2 as iox2

# protocol/src/limits.rs and protocol/src/messages.rs: the same #[repr(C)] layouts under
# the same iceoryx2 type names (iceoryx2 checks name, size and alignment on open).
MAX_OBS_DIM = 36
MAX_CONTROL_DIM = 4
PAYLOAD_DIM = 4


class StepHeader(ctypes.Structure):
    _fields_ = [("step", ctypes.c_uint64), ("n_envs", ctypes.c_uint32), ("n_agents", ctypes.c_uint32)]

    @staticmethod
    def type_name():
        return "pdc::StepHeader"


class ObsHeader(ctypes.Structure):
    _fields_ = [("step", StepHeader), ("obs_dim", ctypes.c_uint32), ("control_dim", ctypes.c_uint32)]

    @staticmethod
    def type_name():
        return "pdc::ObsHeader"


class ObsRecord(ctypes.Structure):
    _fields_ = [
        ("obs", ctypes.c_float * MAX_OBS_DIM),
        ("payload", ctypes.c_float * PAYLOAD_DIM),
        ("reward", ctypes.c_float),
        ("terminated", ctypes.c_uint8),
        ("truncated", ctypes.c_uint8),
        ("_pad", ctypes.c_uint8 * 2),
    ]

    @staticmethod
    def type_name():
        return "pdc::ObsRecord"


class ActionHeader(ctypes.Structure):
    _fields_ = [("step", ctypes.c_uint64), ("agent", ctypes.c_uint32), ("last", ctypes.c_uint32)]

    @staticmethod
    def type_name():
        return "pdc::ActionHeader"


class ActionRecord(ctypes.Structure):
    _fields_ = [
        ("control", ctypes.c_float * MAX_CONTROL_DIM),
        ("payload", ctypes.c_float * PAYLOAD_DIM),
        ("priority", ctypes.c_uint8),
        ("_pad", ctypes.c_uint8 * 3),
    ]

    @staticmethod
    def type_name():
        return "pdc::ActionRecord"


class DeliveryRecord(ctypes.Structure):
    _fields_ = [
        ("payload", ctypes.c_float * PAYLOAD_DIM),
        ("receivers", ctypes.c_uint32),
        ("round", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        return "pdc::DeliveryRecord"


def fail(code, message):
    print(f"observe: {message}", file=sys.stderr)
    sys.exit(code)


def open_services(node, wait_s):
    """Opens the three publish-subscribe services, waiting up to wait_s for them."""
    specs = [
        ("pdc/obs", ObsRecord, ObsHeader),
        ("pdc/actions", ActionRecord, ActionHeader),
        ("pdc/delivery", DeliveryRecord, StepHeader),
    ]
    deadline = time.monotonic() + wait_s
    subscribers = []
    for name, payload, header in specs:
        while True:
            try:
                service = (
                    node.service_builder(iox2.ServiceName.new(name))
                    .publish_subscribe(iox2.Slice[payload])
                    .user_header(header)
                    .open()
                )
                break
            except Exception as e:  # the deployment may still be starting
                if time.monotonic() > deadline:
                    fail(2, f"no deployment's service {name} within {wait_s} s ({type(e).__name__}: {e})")
                time.sleep(0.05)
        try:
            subscribers.append(service.subscriber_builder().create())
        except Exception as e:  # e.g. ExceedsMaxSupportedSubscribers: all 4 seats taken
            fail(6, f"cannot subscribe to {name} ({type(e).__name__}: {e}); the services "
                 "leave room for 4 observers, and that many may already be attached")
    return subscribers


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("--every", type=int, default=100, help="print every K-th step (default 100)")
    ap.add_argument("--lines", type=int, default=0, help="stop after L lines (default: until the run ends)")
    ap.add_argument("--wait-s", type=float, default=10.0, help="how long to wait for the deployment")
    ap.add_argument("--idle-s", type=float, default=5.0, help="no sample this long: the run ended")
    args = ap.parse_args()
    if args.every < 1:
        fail(2, f"--every {args.every}: must be at least 1")

    config_path = os.path.join(args.run_dir, "iceoryx2.toml")
    run_config = os.path.join(args.run_dir, "config.toml")
    deadline = time.monotonic() + args.wait_s
    while not (os.path.exists(config_path) and os.path.exists(run_config)):
        if time.monotonic() > deadline:
            fail(2, f"{config_path}: not found (is a deployment writing into {args.run_dir}?)")
        time.sleep(0.05)
    with open(run_config, "rb") as f:
        n = tomllib.load(f)["n_agents"]

    try:
        iox_config = iox2.config.from_file(iox2.FilePath.new(config_path))
        node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(f"observer-{os.getpid()}"))
            .config(iox_config)
            .create(iox2.ServiceType.Ipc)
        )
    except Exception as e:
        fail(6, f"iceoryx2 node with {config_path}: {type(e).__name__}: {e}")
    obs_sub, action_sub, delivery_sub = open_services(node, max(0.0, deadline - time.monotonic()))
    print(f"observe: attached to {args.run_dir} (N = {n}), instance 0 of every {args.every}-th step", flush=True)

    levels = {}  # step -> {agent: level}
    deliveries = {}  # step -> [(sender, receivers, round)]
    rewards = {}  # step -> (shared reward of the step that led here, episode ended)
    printed = seen = 0
    last_sample = time.monotonic()
    while True:
        got = False
        while (sample := action_sub.receive()) is not None:
            got = True
            h = sample.user_header().contents
            if not h.last:
                levels.setdefault(h.step, {})[h.agent] = sample.payload()[0].priority
        while (sample := delivery_sub.receive()) is not None:
            got = True
            h = sample.user_header().contents
            records = sample.payload()
            deliveries[h.step] = [(s, records[s].receivers, records[s].round) for s in range(n) if records[s].receivers]
        while (sample := obs_sub.receive()) is not None:
            got = True
            h = sample.user_header().contents.step
            r = sample.payload()[0]
            rewards[h.step] = (r.reward, bool(r.terminated or r.truncated))
        now = time.monotonic()
        if got:
            last_sample = now
        elif now - last_sample > args.idle_s:
            print(f"observe: no sample for {args.idle_s} s: the deployment ended ({seen} complete steps seen)", flush=True)
            return 0
        for step in sorted(s for s in deliveries if len(levels.get(s, {})) == n):
            seen += 1
            if step % args.every == 0:
                sent = " ".join(str(levels[step][a]) for a in range(n))
                frames = ", ".join(f"{s}->{{{','.join(str(j) for j in range(n) if rec >> j & 1)}}}@{rnd}" for s, rec, rnd in deliveries[step]) or "none"
                lost = sum(n - 1 - bin(rec).count("1") for _, rec, _ in deliveries[step])
                reward, ended = rewards.get(step, (float("nan"), False))
                print(f"step {step}: levels [{sent}] delivered {frames} lost links {lost} reward {reward:.3f}{' (episode ended)' if ended else ''}", flush=True)
                printed += 1
                if args.lines and printed >= args.lines:
                    return 0
            for table in (levels, deliveries, rewards):
                for old in [s for s in table if s <= step]:
                    del table[old]
        # Steps the observer saw only in part (its buffers overflowed) never complete.
        for table in (levels, deliveries, rewards):
            for old in [s for s in table if len(table) > 64 and s < max(table) - 64]:
                del table[old]
        try:
            node.wait(iox2.Duration.from_millis(1))
        except iox2.NodeWaitFailure:
            return 0


if __name__ == "__main__":
    sys.exit(main())
