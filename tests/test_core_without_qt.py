"""The pure core imports and works with Qt unavailable (STYLE.md pattern 1)."""

import subprocess
import sys
import textwrap

CORE_PACKAGES = ["surveyor.geometry", "surveyor.survey", "surveyor.sim", "surveyor.devices", "db",
                 "surveyor.workflows", "calib_wizard", "surveyor.fileio", "surveyor.progress",
                 "surveyor.errors", "surveyor.terminal"]


def test_core_packages_import_with_qt_blocked():
    code = textwrap.dedent(
        f"""
        import importlib, pkgutil, sys

        class BlockQt:
            def find_spec(self, name, path=None, target=None):
                if name.split('.')[0] in ('PySide6', 'PyQt5', 'PyQt6', 'shiboken6', 'pyqtgraph'):
                    raise ImportError('Qt is blocked in the pure core: ' + name)
                return None

        sys.meta_path.insert(0, BlockQt())
        imported = []
        for package_name in {CORE_PACKAGES!r}:
            package = importlib.import_module(package_name)
            imported.append(package_name)
            for info in pkgutil.walk_packages(getattr(package, '__path__', []), package_name + '.'):
                # The wizard's Qt pages are the one place Qt is allowed below calib_wizard.
                if info.name.startswith('calib_wizard.ui') or '.commands' in info.name:
                    continue
                importlib.import_module(info.name)
                imported.append(info.name)
        print(len(imported))
        """
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert int(result.stdout.strip()) >= len(CORE_PACKAGES)
