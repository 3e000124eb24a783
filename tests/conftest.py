import gc

import jax
import pytest

jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    """Drop each module's compiled executables when it ends.

    The suite compiles thousands of XLA programs in one process; kept alive,
    their code mappings approached the kernel's limit (vm.max_map_count = 65530)
    and XLA crashed while compiling (a segfault or abort in
    backend_compile_and_load, seen ~75 % into a full run, never in a module run
    on its own). Shared compiled functions live within a module, so clearing
    between modules costs little.
    """
    yield
    jax.clear_caches()
    gc.collect()


# Modules by their time in a full run (seconds of worker time, 2026-12-17, AMD EPYC, 2 workers), heaviest first.
# xdist's loadfile scheduler hands modules to idle workers in collection order, so a heavy module collected
# last (test_specimen.py, alphabetically near the end) ran alone for its last ~4 minutes while the other worker
# idled; collected first, the light modules fill in at the end instead.
HEAVY_FIRST = (
    "test_compact_tables.py", "test_specimen.py", "test_notebooks.py", "test_calibrate_grad.py", "test_contacts.py",
    "test_lab_periodic.py", "test_restart.py", "test_energy.py", "test_lab_triaxial.py", "test_config.py", "test_lab_box.py",
    "test_rolling.py", "test_cli.py", "test_neighbours.py", "test_contact_config.py", "test_clump.py", "test_lab_lattice.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(HEAVY_FIRST)))  # stable: a module's own order is kept
