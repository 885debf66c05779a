"""``coto_sim.quiet_import``: PyBullet's build-time banner never reaches a command's output, and the descriptors
are put back (what the process writes afterwards still arrives)."""
import subprocess
import sys


def test_importing_pybullet_through_coto_sim_prints_no_banner():
    code = ('import sys; from coto_sim.quiet_import import import_pybullet; p = import_pybullet(); '
            'p.connect(p.DIRECT); print("out"); print("err", file=sys.stderr)')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert 'pybullet build time' not in result.stdout + result.stderr
    assert result.stdout == 'out\n' and result.stderr == 'err\n'
