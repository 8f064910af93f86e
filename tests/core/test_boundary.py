"""core must import and work in an interpreter where bpy and mathutils cannot be imported."""

import subprocess
import sys

from sportreg_paths import REPO

SCRIPT = r"""
import builtins, importlib, pkgutil, sys
real_import = builtins.__import__
def guarded(name, *args, **kwargs):
    if name.split('.')[0] in ('bpy', 'mathutils', 'bpy_extras', 'gpu'):
        raise ImportError('blocked: ' + name)
    return real_import(name, *args, **kwargs)
builtins.__import__ = guarded
sys.path.insert(0, sys.argv[1])
import core
names = [m.name for m in pkgutil.walk_packages(core.__path__, 'core.')]
for n in names:
    importlib.import_module(n)
assert not any(k.split('.')[0] in ('bpy', 'mathutils') for k in sys.modules), 'Blender module loaded'
print(len(names))
"""


def test_core_imports_without_blender():
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(REPO)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.strip()) >= 5
