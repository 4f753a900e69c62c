"""``tasks_file`` naming one file or several, in any of the task-file formats (issue 22).

The readers themselves are tested in ``test_sources``; here: that the daemon's config takes
what they give (tasks in file order, fences, rally points), refuses what spans files (an id
twice, a fence changed on reload) with one line naming the file, and shows it in check-config.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from gcs_alloc.daemon.config import load_config, reload_tasks
from gcs_alloc.errors import ConfigError
from gcs_alloc.sources import read_source

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data" / "sources"
GCS_ALLOC = REPO / ".venv" / "bin" / "gcs-alloc"

HEAD = """\
links = ["udpin:127.0.0.1:14540"]

[fleet]
system_ids = [1, 2]

[frame]
origin = "home"
lat_deg = 47.397742
lon_deg = 8.545594
alt_msl_m = 488.0

[routes]
enabled = true
"""


def _config(tmp_path: Path, tasks_file: str, *files: str) -> Path:
    for name in files:
        shutil.copy(DATA / name, tmp_path / name)
    path = tmp_path / "daemon.toml"
    path.write_text(f"tasks_file = {tasks_file}\n" + HEAD)
    return path


def test_a_list_of_files_in_several_formats_gives_their_tasks_and_fences_in_order(
        tmp_path: Path) -> None:
    path = _config(tmp_path, '["site.plan", "tasks.csv", "site.geojson"]',
                   "site.plan", "tasks.csv", "site.geojson")
    config = load_config(path)
    parts = [read_source(tmp_path / n) for n in ("site.plan", "tasks.csv", "site.geojson")]
    assert config.tasks == tuple(t for p in parts for t in p.tasks)
    assert config.settings.fences == tuple(f for p in parts for f in p.fences)
    assert config.settings.rally == tuple(r for p in parts for r in p.rally)
    assert config.settings.fences and config.settings.rally  # the plan has both
    assert [(f.format, len(f.tasks)) for f in config.task_files] == [
        (p.format, len(p.tasks)) for p in parts]
    assert config.tasks_path == tmp_path / "site.plan"


def test_one_toml_tasks_file_is_still_read_as_before(tmp_path: Path) -> None:
    (tmp_path / "tasks.toml").write_text(
        '[[tasks]]\nid = "A"\nlat_deg = 47.3978\nlon_deg = 8.5457\nalt_rel_m = 10.0\n')
    config = load_config(_config(tmp_path, '"tasks.toml"'))
    assert [t.id for t in config.tasks] == ["A"] and config.settings.fences == ()
    assert [f.format for f in config.task_files] == ["toml"]


def test_an_id_twice_across_files_names_both(tmp_path: Path) -> None:
    shutil.copy(DATA / "tasks.csv", tmp_path / "again.csv")
    path = _config(tmp_path, '["tasks.csv", "again.csv"]', "tasks.csv")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value) == (f"{tmp_path / 'again.csv'}: tasks: task id 'C1' is also in "
                               f"{tmp_path / 'tasks.csv'}: ids must be unique across tasks_file")


@pytest.mark.parametrize(("value", "key", "problem"), [
    ('"site.shp"', "file", "unknown kind of tasks file '.shp'"),
    ("[]", "tasks_file", "an empty list: give at least one file"),
    ('["tasks.csv", "tasks.csv"]', "tasks_file[1]", "'tasks.csv' is named twice"),
    ("[3]", "tasks_file", "expected a path (a string), got a number (3)"),
])
def test_a_bad_tasks_file_value_is_one_line(tmp_path: Path, value: str, key: str,
                                            problem: str) -> None:
    (tmp_path / "site.shp").write_text("")
    path = _config(tmp_path, value, "tasks.csv")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key == key and info.value.problem.startswith(problem), str(info.value)


def test_a_task_far_from_home_in_a_task_file_names_its_item(tmp_path: Path) -> None:
    (tmp_path / "far.csv").write_text("id,lat_deg,lon_deg\nNEAR,47.3978,8.5457\nFAR,48.5,8.5457\n")
    with pytest.raises(ConfigError) as info:
        load_config(_config(tmp_path, '"far.csv"'))
    assert info.value.file.endswith("far.csv") and info.value.key == "line 3"  # FAR's
    assert "beyond frame.max_task_distance_m" in info.value.problem


def test_reload_reads_every_file_again_fences_included(tmp_path: Path) -> None:
    path = _config(tmp_path, '["site.geojson", "tasks.csv"]', "site.geojson", "tasks.csv")
    config = load_config(path)
    csv = tmp_path / "tasks.csv"
    csv.write_text(csv.read_text(encoding="utf-8-sig").replace("C3,", "C9,"), encoding="utf-8")
    read = reload_tasks(config)
    assert [t.id for t in read.diff.added] == ["C9"] and [t.id for t in read.diff.removed] == ["C3"]
    assert len(read.tasks) == len(config.tasks)
    assert not read.fences_changed and read.fences == config.settings.fences
    geo = tmp_path / "site.geojson"
    text = geo.read_text()
    assert '"exclusion"' in text
    geo.write_text(text.replace('"exclusion"', '"inclusion"', 1))
    read = reload_tasks(config)
    assert read.fences_changed and read.summary().endswith("; fences changed")
    kinds = [f.kind for f in read.fences]
    assert kinds != [f.kind for f in config.settings.fences] and "inclusion" in kinds
    # Taken in, the next reload of the same files changes nothing.
    config = config.with_reload(read)
    assert config.settings.fences == read.fences
    again = reload_tasks(config)
    assert not again.fences_changed and again.diff.empty


def test_reload_goes_back_to_the_files_fences_after_an_import_added_some(tmp_path: Path) -> None:
    """SIGHUP compares the files' fences with those in force, so fences ``gcs-alloc tasks
    import`` added (not in the files) count as a change, and the files' are applied again."""
    path = _config(tmp_path, '["site.geojson", "tasks.csv"]', "site.geojson", "tasks.csv")
    config = load_config(path)
    imported = read_source(DATA / "site.plan").fences
    assert imported
    read = reload_tasks(config, running=(*config.settings.fences, *imported))
    assert read.fences_changed and read.fences == config.settings.fences
    assert not reload_tasks(config, running=config.settings.fences).fences_changed
    # A config whose tasks are its own [[tasks]] has no fences: an import's go too.
    own = tmp_path / "own.toml"
    own.write_text(HEAD + '\n[[tasks]]\nid = "T1"\nlat_deg = 47.3978\nlon_deg = 8.5457\n'
                   "alt_rel_m = 10\n")
    assert reload_tasks(load_config(own), running=imported).fences_changed


def test_check_config_shows_what_each_file_gave(tmp_path: Path) -> None:
    path = _config(tmp_path, '["site.plan", "tasks.csv"]', "site.plan", "tasks.csv")
    out = subprocess.run([str(GCS_ALLOC), "check-config", str(path)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    plan = read_source(tmp_path / "site.plan")
    assert (f"site.plan (plan): {len(plan.tasks)} tasks, {len(plan.fences)} fences, "
            f"{len(plan.rally)} rally points, {len(plan.skipped)} items skipped") in out.stdout
    assert "tasks.csv (csv): 3 tasks" in out.stdout
    assert "skipped " + plan.skipped[0].split(": ", 1)[1] in out.stdout  # left out, and why


def test_end_action_rally_needs_rally_points(tmp_path: Path) -> None:
    path = _config(tmp_path, '["site.plan", "tasks.csv"]', "site.plan", "tasks.csv")
    path.write_text(path.read_text() + '\n[mission]\nend_action = "rally"\n')
    config = load_config(path)
    assert config.settings.rally, "site.plan has rally points"
    lone = _config(tmp_path, '"tasks.csv"')
    lone.write_text(lone.read_text() + '\n[mission]\nend_action = "rally"\n')
    with pytest.raises(ConfigError) as info:
        load_config(lone)
    assert info.value.key == "mission.end_action" and "needs rally points" in info.value.problem
    # A reload that would leave none is refused; the running ones are kept.
    plan = tmp_path / "site.plan"
    doc = json.loads(plan.read_text())
    doc["rallyPoints"]["points"] = []
    plan.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="no rally point left"):
        reload_tasks(config)
