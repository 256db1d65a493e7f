"""ATE of a log's loop-closed trajectory with the optimize stage re-run over the log's own track and
verification messages, gate on and off (what `fslam replay --from optimize` recomputes)."""
import sys, json
import numpy as np
from fslam.log import open_log
from fslam.eval.ate import compute_ate
from fslam.eval.log_eval import keyframe_poses, _gt_poses
from fslam.eval.ate import Trajectory
from fslam.pipeline.cassette import Cassette, CassetteMode
from fslam.pipeline.stage import StageContext, StageEnv
from fslam.pipeline.stages.optimize import OptimizeConfig, OptimizeStage
from fslam.config import config_from_dict

def ate_mm(tracks, updates, gt):
    opt = keyframe_poses(tracks, updates)
    kf = {t.new_kf_id: t for t in tracks if t.is_keyframe}
    ks = [k for k in sorted(kf) if kf[k].frame in gt]
    est = Trajectory.from_poses(np.array([kf[k].stamp_ns for k in ks]), np.stack([opt[k].rigid() for k in ks]))
    g = Trajectory.from_poses(np.array([gt[kf[k].frame][0] for k in ks]), np.stack([gt[kf[k].frame][1] for k in ks]))
    return compute_ate(est, g).rmse_m * 1e3

def run(path):
    log = open_log(path)
    tracks = log.read_topic("/track/result")
    ver = {m.frame: m for m in log.read_topic("/loop/verification")}
    gt = _gt_poses(log)
    base = config_from_dict(OptimizeConfig, log.run_info.config.get("optimize", {}), source=path)
    out = {"logged": ate_mm(tracks, log.read_topic("/optimize/poses"), gt), "odometry": ate_mm(tracks, [], gt)}
    import dataclasses
    from fslam.optimize.pose_graph import Solver
    from fslam.pipeline.stages.optimize import CovarianceSource
    variants = {"on": dict(loop_gate=True), "off": dict(loop_gate=False),
                "old_defaults": dict(loop_gate=True, solver=Solver.LM, covariance=CovarianceSource.CONFIG),
                "old_defaults_gate_off": dict(loop_gate=False, solver=Solver.LM, covariance=CovarianceSource.CONFIG)}
    for name, kw in variants.items():
        cfg = dataclasses.replace(base, **kw)
        st = OptimizeStage(cfg, StageEnv(0, False)); cas = Cassette(CassetteMode.REPLAY); rng = np.random.default_rng(0)
        ups = []; added = 0; refused = 0
        for t in tracks:
            inp = {"/track/result": t}
            if t.frame in ver: inp["/loop/verification"] = ver[t.frame]
            o = st.step(StageContext(t.frame, t.stamp_ns, inp, {}, rng, "optimize", cas))
            if "/optimize/poses" in o: ups.append(o["/optimize/poses"])
            if "/optimize/loops" in o:
                added += sum(d.added for d in o["/optimize/loops"].decisions); refused += sum(not d.added for d in o["/optimize/loops"].decisions)
        out["ate_" + name] = ate_mm(tracks, ups, gt)
        out["added_" + name] = added
        out["refused_" + name] = refused
    return out

for p in sys.argv[1:]:
    print(json.dumps({"log": p, **{k: round(v, 2) if isinstance(v, float) else v for k, v in run(p).items()}}), flush=True)
