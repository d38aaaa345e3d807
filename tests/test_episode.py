"""One short closed-loop episode in MuJoCo: impulse reconstruction, log, limits."""

import numpy as np

from jaxpoke import TABLE_I
from jaxpoke.logs import load_log, save_log
from jaxpoke.sim.episode import EpisodeConfig, run_episode

# Reconstructed (tactile) impulse against the tool's impulse on the object,
# m dv minus the table's friction impulse over the contact window [relative].
_IMPULSE_TOLERANCE = 0.10


def test_short_closed_loop_episode(tmp_path):
    obj = TABLE_I["box1"]
    stages = []
    result = run_episode(obj, (0.5, -0.05, 0.0), (0.62, -0.02, 0.0),
                         EpisodeConfig(poke_budget=1, rest_frames=4), seed=0,
                         progress=lambda stage, fraction, message: stages.append(stage))
    assert stages[0] == "observe" and stages[-1] == "done"
    assert len(result.pokes) == 1, result.notes
    rec = result.pokes[0]
    assert rec.contact
    tool_impulse = rec.momentum_change - rec.table_impulse
    rel = np.linalg.norm(rec.reconstructed_impulse - tool_impulse) / np.linalg.norm(tool_impulse)
    assert rel <= _IMPULSE_TOLERANCE, (rec.reconstructed_impulse, tool_impulse)
    v = result.violations
    assert v.position == 0 and v.torque == 0
    # Transit waypoints above the object and a reference that stays in the joint
    # range: no velocity-limit ticks and nothing but the tool tip touches the object.
    assert v.velocity == 0 and v.arm_object == 0, v
    assert result.qp_timings.shape[1] == 3 and len(result.qp_timings) > 1000
    assert result.log is not None
    path = save_log(result.log, tmp_path / "episode.csv")
    loaded = load_log(path)
    assert len(loaded) == 1 and loaded.force_trace is not None and loaded.pose_track is not None
