import subprocess
import sys

import pytest

NUMPY_ONLY = ["m2da", "m2da.config", "m2da.preprocess", "m2da.objects", "m2da.tracking", "m2da.geometry",
              "m2da.controller", "m2da.saliency"]


@pytest.mark.parametrize("module", NUMPY_ONLY)
def test_numpy_only_modules_do_not_import_torch(module):
    code = f"import sys, {module}; sys.exit(1 if 'torch' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0, f"{module} imports torch"


@pytest.mark.parametrize("module, forbidden", [
    ("client.client", ("m2da", "service", "sim_client", "torch")),
    ("client.foxglove", ("m2da", "service", "sim_client", "torch")),
    ("sim_client.cli", ("service", "torch")),
    ("sim_client.service_agent", ("service", "torch")),
    ("sim_client.demo", ("service", "torch")),
    ("sim_client.evaluate", ("service", "torch")),
    ("sim_client.mcap_controller", ("service", "torch")),
    ("sim_client.mcap_redlights", ("service", "torch")),
])
def test_dependency_direction(module, forbidden):
    code = (f"import sys, {module}; bad = [m for m in sys.modules if m.split('.')[0] in {forbidden!r}]; "
            "print(bad); sys.exit(1 if bad else 0)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, f"{module} imports {run.stdout}"
