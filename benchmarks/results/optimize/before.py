import json, sys, time
import numpy as np
sys.path.insert(0, "/tmp/h5_old")
from fslam.msgs import PoseUpdate, codec_for
from fslam.optimize.pose_graph import PoseGraph, PoseGraphConfig, Solver
from fslam.optimize.synthetic import synthetic_pose_graph
import fslam; assert fslam.__file__.startswith("/tmp/h5_old"), fslam.__file__
n = int(sys.argv[1]); solver = Solver(sys.argv[2])
codec = codec_for(PoseUpdate)
case = synthetic_pose_graph(n, loops_per_100=5.0, seed=0)
loops_at = {}
for a, b, T in case.loops: loops_at.setdefault(b, []).append((a, b, T))
g = PoseGraph(PoseGraphConfig(solver=solver))
ms = np.zeros(n); cpu = np.zeros(n); nbytes = np.zeros(n); held = []
for k in range(n):
    guess = np.eye(4) if k == 0 else g.pose_estimate(k - 1) @ case.odometry[k - 1]
    g.add_keyframe(k, guess)
    if k: g.add_odometry(k - 1, k, case.odometry[k - 1])
    for l in loops_at.get(k, []): g.add_loop(*l)
    t0, c0 = time.perf_counter(), time.process_time()
    res = g.optimize()
    ms[k] = (time.perf_counter() - t0) * 1e3; cpu[k] = (time.process_time() - c0) * 1e3
    if k in loops_at:
        u = PoseUpdate(k, k, k + 1, tuple(int(i) for i in res.kf_ids), res.T_world_kf, res.scale, len(res.loops),
                       np.zeros((len(res.loops), 2), dtype=np.int64), np.array([lp.weight for lp in res.loops]),
                       res.iterations, res.error_before, res.error_after)
        nbytes[k] = len(codec.encode(u)); held.append(len(res.kf_ids))
truth = np.stack(case.T_world_kf)
q = np.array_split(np.arange(n), 4)
print(json.dumps(dict(code="before (" + sys.argv[2] + ", full updates)", n_keyframes=n, n_loops=len(case.loops),
    ms_per_keyframe=ms.sum() / n, cpu_ms_per_keyframe=cpu.sum() / n, ms_max=ms.max(), cpu_ms_max=cpu.max(),
    ms_per_keyframe_by_quarter=[ms[i].mean() for i in q], cpu_ms_per_keyframe_by_quarter=[cpu[i].mean() for i in q],
    update_bytes_per_keyframe=nbytes.sum() / n, update_bytes_per_keyframe_by_quarter=[nbytes[i].mean() for i in q],
    keyframes_per_update_mean=float(np.mean(held)),
    ate_m=float(np.sqrt(np.mean(np.sum((res.T_world_kf[:, :3, 3] - truth[:, :3, 3]) ** 2, axis=1)))))))
