"""Installs the ctypes package with the shared library copied beside it:
`make shared` is run in the repository first when build/libppdsbi.so is
missing (needs make and a C compiler, as the rest of ppdsbi)."""
import os
import shutil
import subprocess
import sys

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
LIB = "libppdsbi.dylib" if sys.platform == "darwin" else "libppdsbi.so"


class BuildWithLibrary(build_py):
    def run(self):
        built = os.path.join(REPO, "build", LIB)
        if not os.path.exists(built):
            subprocess.run(["make", "-C", REPO, "shared"], check=True)
        shutil.copy2(built, os.path.join(HERE, "ppdsbi", LIB))
        try:
            super().run()
        finally:
            os.remove(os.path.join(HERE, "ppdsbi", LIB))


setup(cmdclass={"build_py": BuildWithLibrary})
