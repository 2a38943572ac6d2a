import jax
import numpy as np
import pytest

# Tests that took 10 s or more in ``pytest --durations`` over the whole suite (2-core CPU
# shared with other jobs), and those that then took 6 s or more in the fast subset (they
# pay the compiles the slower tests paid before), by file and function (every
# parametrization): marked ``slow``, with every notebook, so that ``pytest -m "not slow"``
# is the fast subset.
SLOW = {
    "test_api_docs.py": (
        "test_api_reference_builds_without_warnings",
    ),
    "test_bootstrap.py": (
        "test_a_shaped_search_reports_theta_and_learns_where_ps_knows",
        "test_a_tiled_skill_is_empty_cell_by_cell",
        "test_alpha_once_learned_leaves_the_first_search_unregularized",
        "test_hindsight_consolidates_at_the_achieved_task",
        "test_hybrid_search_counts_its_manifold_rollouts",
        "test_many_learners_in_one_call_without_recompiling",
        "test_mode_always_optimizes_every_task",
        "test_only_successful_results_are_consolidated",
        "test_python_loop_and_scan_agree",
        "test_start_from_nearest_reuses_a_solved_theta",
        "test_warm_start_options_count_every_rollout",
    ),
    "test_callback.py": (
        "test_numpy_task_equals_the_jax_task_and_batches_every_learner",
    ),
    "test_cli.py": (
        "test_quick_main_job_bootstraps",
        "test_the_reference_searches_with_its_own_sigma0",
    ),
    "test_contextual.py": (
        "test_bad_inputs_raise_naming_the_argument",
        "test_ill_conditioned_covariance_keeps_sigma_finite",
        "test_policy_error_falls_by_orders_of_magnitude",
        "test_vmap_over_seeds_equals_unbatched",
    ),
    "test_contextual_benchmark.py": (
        "test_quick_ccmaes_run_writes_monotone_curves",
    ),
    "test_distributed.py": (
        "test_cli_distributed_two_processes_one_writer",
        "test_two_processes_equal_one_and_resume_after_a_kill",
    ),
    "test_elm.py": (
        "test_os_elm_equals_batch_ridge_after_k_updates",
    ),
    "test_fallback.py": (
        "test_a_fallback_that_is_not_due_changes_nothing_and_costs_nothing",
        "test_a_fallback_with_its_own_cap_runs_past_the_given_up_searchs_cap",
        "test_a_learner_with_the_fallback_runs_under_x64",
        "test_a_retried_solution_from_ps_side_goes_into_the_memory_alone",
        "test_a_retry_after_a_fallback_that_failed_counts_every_rollout",
        "test_a_search_stuck_in_a_basin_gives_up_and_the_search_from_home_solves",
        "test_a_task_still_unsolved_gets_a_last_search_from_home_with_its_own_cap",
        "test_a_two_stage_search_from_home_that_stalls_falls_back_to_the_full_space",
        "test_the_fallback_keeps_the_given_up_best_unless_it_reaches_its_task_reward",
        "test_the_fallback_solves_after_an_anchor_in_the_wrong_basin_and_its_own_restarts",
        "test_the_learner_falls_back_where_ps_points_into_the_wrong_basin",
        "test_the_retry_after_a_search_from_ps_side_and_where_every_search_solves",
    ),
    "test_files.py": (
        "test_a_second_run_on_the_same_folder_exits_2_and_the_first_completes",
        "test_malformed_checkpoints_are_one_clear_error",
        "test_malformed_skill_files_are_one_clear_error",
    ),
    "test_io.py": (
        "test_history_file",
        "test_killed_run_resumes_to_the_same_history",
        "test_skill_round_trip_and_resume_learning",
    ),
    "test_reaching.py": (
        "test_c_backend_history_is_bit_identical_whatever_the_thread_count",
        "test_mjx_and_the_c_engine_agree",
    ),
    "test_readme.py": (
        "test_readme_callback_example_runs_and_learns",
        "test_readme_library_example_runs",
        "test_readme_own_task_example_runs_and_learns",
    ),
    "test_reliability.py": (
        "test_injected_nan_and_inf_rollouts_do_not_poison_learning",
        "test_learner_runs_under_x64",
        "test_os_elm_stays_stable_over_10000_updates",
        "test_same_key_same_history_other_key_other_history",
    ),
    "test_search.py": (
        "test_every_search_solves_shifted_sphere_and_rotated_ellipsoid",
        "test_non_finite_rewards_rank_worst",
        "test_pg_search_with_adam_reaches_1e6_on_a_10d_sphere",
        "test_polish_never_trades_a_solved_result_for_a_nearer_unsolved_one",
        "test_reaches_threshold_on_shifted_sphere_under_jit_vmap",
        "test_restarts_leave_a_stuck_start_and_polish_goes_on",
        "test_slow_progress_restarts_where_the_reference_says",
        "test_solved_first_stops_at_the_first_success_and_equals_the_default_without_alpha",
        "test_start_done_and_generation_cap",
        "test_vmapped_search_equals_single_search",
    ),
    "test_sharding.py": (
        "test_sharded_batch_equals_single_device",
    ),
    "test_show.py": (
        "test_show_renders_a_reaching_skill",
    ),
    "test_skills.py": (
        "test_manifold_stage_finds_the_task_a_biased_skill_solves",
        "test_tiled_skill_equals_one_sub_skill_per_cell",
    ),
    "test_studies.py": (
        "test_arm_regularization_trends_and_cells",
        "test_sine_tube_grid_trends_and_cells",
    ),
    "test_subspace.py": (
        "test_stage_one_moves_only_the_subspace_and_counts_whole_generations",
        "test_the_learner_counts_stage_one_and_runs_it_for_searches_from_home",
    ),
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = getattr(item, "originalname", item.name)
        if item.path.suffix == ".ipynb" or name in SLOW.get(item.path.name, ()):
            item.add_marker(pytest.mark.slow)


@pytest.fixture
def key():
    return jax.random.key(0)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
