"""addon/core must run without Blender: worker threads, scripts and tests use it with no bpy."""
import ast
import subprocess
import sys
from pathlib import Path

CORE = Path(__file__).resolve().parents[2] / "addon" / "core"


def test_no_core_module_imports_bpy_or_mathutils():
    offenders = []
    for f in CORE.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{f.relative_to(CORE)}: {n}" for n in names if n.split(".")[0] in ("bpy", "mathutils", "gpu")]
    assert not offenders, offenders


def test_every_core_module_imports_with_bpy_blocked():
    modules = sorted(".".join(("addon", "core", *f.relative_to(CORE).with_suffix("").parts))
                     for f in CORE.rglob("*.py") if f.name != "__init__.py")
    code = ("import sys, importlib\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('bpy', 'mathutils', 'gpu'): raise ImportError('blocked: ' + name)\n"
            "sys.meta_path.insert(0, Block())\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "print('ok', len(sys.modules))\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=CORE.parents[1], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.startswith("ok"), res.stderr
