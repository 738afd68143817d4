# Regenerates the values pinned by world/src/multiwalker.rs's
# `spawn_observation_is_pettingzoos`:
#   pip install swig setuptools wheel && pip install --no-build-isolation box2d-py==2.3.5
#   pip install pettingzoo==1.24.3 pygame scipy && python world/tests/pettingzoo_spawn.py
# PettingZoo multiwalker_v9 (pettingzoo 1.24.3, box2d-py 2.3.5): the observation at spawn
# with the sensor noise off, reduced to the paper's 17 values (no lidar, no neighbours).
import pettingzoo.sisl.multiwalker.multiwalker_base as mb
import numpy as np
for n in (3, 6):
    env = mb.MultiWalkerEnv(n_walkers=n, position_noise=0.0, angle_noise=0.0)
    env.seed(1) if hasattr(env, "seed") else None
    env.reset()
    for i, o in enumerate(env.last_obs):
        o = np.asarray(o, dtype=np.float64)
        paper = np.concatenate([o[:14], o[28:31]])
        print(n, i, "[" + ", ".join(f"{v:.6f}" for v in paper) + "]")

# The settled spawn (world::multiwalker::SETTLED): walker 0 of N = 3 after two steps of
# zero action, once Box2D's position solver has closed PettingZoo's 0.53 m joint gap
# (hull offset from its spawn x and above the terrain, hull angle, the four joint angles,
# the package's height above the terrain).
env = mb.MultiWalkerEnv(n_walkers=3, position_noise=0.0, angle_noise=0.0)
env.reset()
for _ in range(2):
    for i in range(3):
        env.step(np.zeros(4), i, i == 2)
w = env.walkers[0]
print(
    "settled: hull_dx %.4f hull_dy %.4f hull_angle %.4f joints [%s] package_dy %.4f"
    % (
        w.hull.position.x - w.init_x,
        w.hull.position.y - mb.TERRAIN_HEIGHT,
        w.hull.angle,
        ", ".join("%.4f" % j.angle for j in w.joints),
        env.package.position.y - mb.TERRAIN_HEIGHT,
    )
)
