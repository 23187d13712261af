"""Text dumps for LPP/pizza users: the deck writes them, scene.toml points at them, and the
binary default keeps every scene id it had before the option existed."""

from dataclasses import replace

from drumlig.cli import main
from drumlig.render.folder import deck_texts
from drumlig.render.record import RunRecord
from drumlig.render.scene import Scene, small_scene

#: Scene ids drumlig 0.2.0 gave, before ``output.dump_format`` existed.
IDS_BEFORE = {"paper": "139b1a23130a", "small": "6eee801d3d84"}


def test_the_binary_default_keeps_the_ids_of_earlier_scenes():
    # the small scene of 0.2.0 (48 facets around a circle, overfill 2; cheaper since)
    # (and height-trimmed, as every bed was before drumlig 0.4)
    old_small = small_scene().updated(fill={"overfill": 2.0, "trim": "height"},
                                      numerics={"mesh_size": 0.008, "min_segments": 48})
    assert Scene().updated(fill={"trim": "height"}).id == IDS_BEFORE["paper"] and old_small.id == IDS_BEFORE["small"]
    text = small_scene().replace(output=replace(small_scene().output, dump_format="text"))
    assert text.id != small_scene().id


def test_text_dumps_in_the_deck_and_the_record(tmp_path, capsys):
    main(["render", "--small", "--dump-format", "text", "--out", str(tmp_path), "--name", "t"])
    run = tmp_path / "t"
    deck = (run / "deck.lmp").read_text()
    assert "dumps/ring_*.dump" in deck and "dumps/full_*.dump" in deck and "dumps/settled_*.dump" in deck
    assert ".bin" not in deck
    out = RunRecord.load(run).output
    assert out["ring_dumps"].endswith(".dump") and out["full_dumps"].endswith(".dump")
    fresh, _ = deck_texts(small_scene())
    assert "dumps/full_*.bin" in fresh
