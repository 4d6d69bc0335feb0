"""eval/regenerate.py: every entry names a bench config or script that exists, in an order where
derived tables come after the runs they read; unknown entries are refused."""

from eval_scripts import load_eval_script


def test_entries_name_existing_configs_and_scripts_in_dependency_order():
    from l2s_mj.benchmark.config import config_names

    regenerate = load_eval_script("regenerate")
    names = [entry.name for entry in regenerate.ENTRIES]
    assert len(names) == len(set(names))
    configs = set(config_names())
    for entry in regenerate.ENTRIES:
        if entry.config:
            assert entry.config in configs, entry.name
        else:
            assert (regenerate.ROOT / entry.argv[0]).is_file(), entry.name
    runs = [i for i, entry in enumerate(regenerate.ENTRIES) if entry.config]
    assert max(runs) < names.index("dynamics") < names.index("readme_table") < names.index("refactor_guard")
    assert regenerate.ENTRIES[names.index("beyond_vs_bf16")].needs_bfloat16


def test_commands_hold_no_absolute_path_and_unknown_entries_are_refused(capsys):
    regenerate = load_eval_script("regenerate")
    assert regenerate.main(["--list"]) == 0
    listed = capsys.readouterr().out
    assert "/work/" not in listed and str(regenerate.ROOT) not in listed
    assert "build/regenerate/travel_lambda_sweep" in listed
    assert regenerate.main(["--only", "quick", "nonsense"]) == 2
    assert "unknown entries nonsense" in capsys.readouterr().err
