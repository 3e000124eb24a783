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
