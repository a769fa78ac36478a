"""Build hook: ship the top-level ``planners/`` and ``experiments/`` folders in the wheel.

They stay the source of truth at the top of the checkout; a (non-editable) build copies every
file in them into the package as ``scc_opt/_data/<folder>/``, where
:mod:`scc_opt.core.resources` finds them through :mod:`importlib.resources`. ``MANIFEST.in`` puts
the same folders into the sdist, so a wheel built from the sdist has them too. An editable
install reads the checkout's folders directly. All other metadata is in ``pyproject.toml``.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

CONFIG_FOLDERS = ("planners", "experiments")


class build_py_with_configs(build_py):
    """``build_py`` that also copies the config folders into ``scc_opt/_data``."""

    def _config_files(self):
        for folder in CONFIG_FOLDERS:
            src = Path(folder)
            if not src.is_dir():
                raise FileNotFoundError(f"{src.resolve()}: the shipped config folder is missing")
            for f in sorted(src.rglob("*")):
                rel = f.relative_to(src)
                if f.is_file() and not any(p.startswith((".", "__pycache__")) for p in rel.parts):
                    yield f, Path(self.build_lib, "scc_opt", "_data", folder, rel)

    def run(self):
        super().run()
        if self.editable_mode:  # editable installs read the checkout's folders
            return
        # a build folder reused from an earlier build may hold configs deleted since
        shutil.rmtree(Path(self.build_lib, "scc_opt", "_data"), ignore_errors=True)
        for src, dst in self._config_files():
            self.mkpath(str(dst.parent))
            self.copy_file(str(src), str(dst))

    def get_outputs(self, include_bytecode=True):
        outputs = super().get_outputs(include_bytecode)
        if self.editable_mode:
            return outputs
        return outputs + [str(dst) for _, dst in self._config_files()]


setup(cmdclass={"build_py": build_py_with_configs})
