"""Per-sample cost of the N-DOF node stages (NdPassivationStage runs all four controllers)."""
import time
from edcc_ros.core.multidof_graph import NdPassivationStage, NdEnvironmentStage, make_kinematics, joint_reference
from edcc_ros.core.multidof import MultiDofPassivator
from edcc_ros.core.multidof_scenarios import get_nd_scenario
sc = get_nd_scenario('wall_3d_slide')
env = sc.make_environment(); kin = make_kinematics('cartesian', 3)
es = NdEnvironmentStage(kin, env, joint_reference(kin, env, sc.start))
ps = NdPassivationStage(1e-3, 3, 1, 'edcc', guards=sc.guards)
one = MultiDofPassivator(1e-3, 3, 'edcc_normal', guards=sc.guards)
q = [0.1, 0.05, 0.1]; qd = [0.01, 0.0, -0.01]; a = [0.0] * 3
n = 20000
for name, fn in (('environment stage', lambda: es.evaluate(q, qd)),
                 ('passivation stage (4 controllers)', lambda: ps.step(q, qd, es.fc, a, es.reference, es.contact)),
                 ('one MultiDofPassivator edcc_normal', lambda: one.step(q, qd, es.fc, a, es.reference, [es.contact[0]], [es.contact[2:5]]))):
    t = time.perf_counter()
    for k in range(n):
        q[0] += 1e-7
        fn()
    print(f'{name}: {(time.perf_counter() - t) / n * 1e6:.1f} us/sample')
