# The Box2D side of `physics = "box2d"`: one PettingZoo multiwalker_v9 instance (its
# MultiWalkerEnv, pybox2d's Box2D 2.3.10), driven by one world instance over stdin/stdout.
# The world embeds this file and starts it as `python -c SOURCE N FORWARD_REWARD`.
#
# Little-endian binary, one request then one reply:
#   request  u8 op; op 1 reset: u64 seed; op 2 step: N*4 f32 actions;
#            op 3 replay: u64 seed, u32 k, k*N*4 f32 actions (reset, then k steps)
#   reply    u8 0, then f32 shared reward, u8 ended, N*17 f32 observations,
#            N*4 f32 payloads (hull x, y, vx, vy), f32 package displacement,
#            u32 fallen walkers, f32 package x, N f32 hull x
#            or u8 1, u32 length, UTF-8 message (a failure; the server then exits)
# At start the server sends one reply of the second kind, or u8 0 and u32 17 once ready.
import struct
import sys


def fail(message):
    data = message.encode()
    sys.stdout.buffer.write(struct.pack("<BI", 1, len(data)) + data)
    sys.stdout.buffer.flush()
    sys.exit(1)


try:
    import numpy as np
    from pettingzoo.sisl.multiwalker import multiwalker_base as mw
except Exception as e:  # a missing package is the common case: say which
    fail(f"cannot import PettingZoo's multiwalker ({type(e).__name__}: {e}); "
         f"python {sys.executable}: run launch/setup-box2d.sh")

N = int(sys.argv[1])
FORWARD_REWARD = float(sys.argv[2])
OBS = 17  # PettingZoo's 31 less lidar (14-23) and neighbours (24-27): the paper's variant


def proprioception(walker):
    # PettingZoo's first 24 entries without the ten lidar ray casts: the rays cost a
    # fifth of a step and the paper's variant drops them (they never touch the physics).
    h, j, legs = walker.hull, walker.joints, walker.legs
    vel = h.linearVelocity
    return [
        h.angle,
        2.0 * h.angularVelocity / mw.FPS,
        0.3 * vel.x * (mw.VIEWPORT_W / mw.SCALE) / mw.FPS,
        0.3 * vel.y * (mw.VIEWPORT_H / mw.SCALE) / mw.FPS,
        j[0].angle, j[0].speed / mw.SPEED_HIP, j[1].angle + 1.0, j[1].speed / mw.SPEED_KNEE,
        1.0 if legs[1].ground_contact else 0.0,
        j[2].angle, j[2].speed / mw.SPEED_HIP, j[3].angle + 1.0, j[3].speed / mw.SPEED_KNEE,
        1.0 if legs[3].ground_contact else 0.0,
    ] + [0.0] * 10


MOTORS = ((0, mw.SPEED_HIP), (1, mw.SPEED_KNEE), (2, mw.SPEED_HIP), (3, mw.SPEED_KNEE))


def apply_action(walker, action):
    # PettingZoo's motor settings in float arithmetic instead of eight numpy calls per
    # walker (a sixth of a step): the same values bit for bit (the test checks).
    for k, speed in MOTORS:
        a = float(action[k])
        joint = walker.joints[k]
        joint.motorSpeed = float(speed * (1.0 if a > 0 else -1.0 if a < 0 else 0.0))
        joint.maxMotorTorque = float(mw.MOTORS_TORQUE * min(abs(a), 1.0))


mw.BipedalWalker.get_observation = proprioception
mw.BipedalWalker.apply_action = apply_action

env = mw.MultiWalkerEnv(
    n_walkers=N,
    position_noise=0.0,  # the port senses exactly; so does this side
    angle_noise=0.0,
    forward_reward=FORWARD_REWARD,
    terminate_reward=-100.0,
    fall_reward=-10.0,
    shared_reward=True,
    terminate_on_fall=True,
    remove_on_fall=True,
    max_cycles=10**9,  # the world's time limit ends episodes, not PettingZoo's
)
spawn_x = 0.0
hull_x = [0.0] * N


def reset(seed):
    global spawn_x
    env._seed(int(seed))
    env.reset()
    spawn_x = float(np.mean(env.start_x))


def step(actions):
    for i in range(N):
        env.step(actions[4 * i:4 * i + 4], i, i == N - 1)


def reply(reward, ended):
    out = [struct.pack("<BfB", 0, reward, ended)]
    obs, pay = [], []
    for i, walker in enumerate(env.walkers):
        o = env.last_obs[i]
        obs.extend(o[:14])
        obs.extend(o[28:31])
        if walker.hull is None:  # removed on its fall: the episode has ended
            pay.extend((0.0, 0.0, 0.0, 0.0))
        else:
            p, v = walker.hull.position, walker.hull.linearVelocity
            pay.extend((p.x, p.y, v.x, v.y))
            hull_x[i] = p.x
    out.append(struct.pack(f"<{N * OBS}f", *obs))
    out.append(struct.pack(f"<{N * 4}f", *pay))
    px = env.package.position.x
    fallen = int(np.sum(env.fallen_walkers))
    out.append(struct.pack("<fIf", px - spawn_x, fallen, px))
    out.append(struct.pack(f"<{N}f", *hull_x))
    sys.stdout.buffer.write(b"".join(out))
    sys.stdout.buffer.flush()


def read(n):
    data = sys.stdin.buffer.read(n)
    if len(data) < n:
        sys.exit(0)  # the world closed the pipe: it has ended
    return data


sys.stdout.buffer.write(struct.pack("<BI", 0, OBS))
sys.stdout.buffer.flush()
A = 4 * N
while True:
    op = read(1)[0]
    if op == 1:
        reset(struct.unpack("<Q", read(8))[0])
        reply(0.0, 0)
    elif op == 2:
        step(np.frombuffer(read(4 * A), dtype="<f4").astype(np.float64))
        reply(float(env.last_rewards[0]), int(all(env.last_dones)))
    elif op == 3:
        seed, k = struct.unpack("<QI", read(12))
        actions = np.frombuffer(read(4 * A * k), dtype="<f4").astype(np.float64)
        reset(seed)
        for s in range(k):
            step(actions[s * A:(s + 1) * A])
        reward = float(env.last_rewards[0]) if k else 0.0
        reply(reward, int(k > 0 and all(env.last_dones)))
    else:
        fail(f"unknown request {op}")
