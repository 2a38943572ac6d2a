import atexit
import os
import shutil
import tempfile

# One persistent XLA compilation cache for the test run, this process and every subprocess
# (the CLI runs, the notebooks' kernels): a program compiled once (e.g. ``planar-arm
# --quick``'s chunk) is loaded, not compiled again, by the next process that builds the
# same program. Executables are the same, so are results; removed when the run ends.
_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ  # else the user's, kept
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxps-tests-xla-")
_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"]
if _OWN_CACHE:
    atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", _CACHE)

# The fast subset, ``pytest -m "not slow"``: the unit-level tests. Marked ``slow`` are the
# notebooks, every test of the files that compile whole learners or run the CLI, and the
# tests of the other files that took 5 s or more in ``pytest --durations`` on a 2-core CPU.
SLOW_FILES = {
    "test_api_docs.py", "test_callback.py", "test_cli.py", "test_contextual_benchmark.py",
    "test_distributed.py", "test_fallback.py", "test_files.py", "test_io.py",
    "test_learner.py", "test_reaching.py", "test_readme.py", "test_reliability.py",
    "test_run_stops.py", "test_sharding.py", "test_show.py", "test_stages.py",
    "test_studies.py", "test_subspace.py", "test_compiled_once.py",
}
SLOW = {
    "test_active.py": ("test_a_config_that_chooses_is_run_active_and_batches_as_the_learner",),
    "test_reference.py": (
        "test_the_reference_searches_on_the_task_reward_alone_whatever_the_alpha",
        "test_the_chunked_reference_equals_the_reference_in_one_call",
        "test_jaxps_run_s_reference_finds_its_program_compiled",
    ),
    "test_select.py": (
        "test_errors_and_form_follow_the_rule",
        "test_an_exact_polynomial_map_is_predicted_by_that_polynomial",
        "test_the_default_learner_selects_and_records_its_form",
    ),
    "test_benchmark_scripts.py": ("test_script_runs_and_writes_its_json",),
    "test_contextual.py": (
        "test_bad_inputs_raise_naming_the_argument",
        "test_ill_conditioned_covariance_keeps_sigma_finite",
        "test_policy_error_falls_by_orders_of_magnitude",
        "test_vmap_over_seeds_equals_unbatched",
    ),
    "test_elm.py": ("test_os_elm_equals_batch_ridge_after_k_updates",),
    "test_export.py": ("test_reaching_export_is_the_dmp_rollout_of_ps",),
    "test_hyperparameters.py": ("test_the_rule_lets_ps_alone_solve_held_out_throws",),
    "test_search.py": (
        "test_every_search_solves_shifted_sphere_and_rotated_ellipsoid",
        "test_non_finite_rewards_rank_worst",
        "test_pg_search_with_adam_reaches_1e6_on_a_10d_sphere",
        "test_polish_goes_on_after_the_threshold",
        "test_polish_never_trades_a_solved_result_for_a_nearer_unsolved_one",
        "test_reaches_threshold_on_shifted_sphere_under_jit_vmap",
        "test_solved_first_stops_at_the_first_success_and_equals_the_default_without_alpha",
        "test_start_done_and_generation_cap",
        "test_vmapped_search_equals_single_search",
    ),
    "test_skills.py": (
        "test_manifold_stage_finds_the_task_a_biased_skill_solves",
        "test_tiled_skill_equals_one_sub_skill_per_cell",
    ),
    "test_stop_signals.py": (
        "test_a_second_signal_stops_a_run_that_waits_on_a_chunk",
        "test_sigint_to_the_main_job_says_at_once_and_a_second_stops_it",
    ),
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = getattr(item, "originalname", item.name)
        if (item.path.suffix == ".ipynb" or item.path.name in SLOW_FILES
                or name in SLOW.get(item.path.name, ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture
def key():
    return jax.random.key(0)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
