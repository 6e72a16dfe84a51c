"""Reading manifests for `biteask record`: targets, context items, splits, bad input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog
from biteask.record import load_manifest
from openai_testkit import FLAIR, FLAIR_MISSING, make_png, write_manifest

CATALOG = default_catalog()


def manifest(tmp_path: Path, entries: list[dict[str, Any]]) -> Path:
    for i, entry in enumerate(entries):
        make_png(tmp_path / entry["file"], color=(i * 20 % 255, 50, 50))
    return write_manifest(tmp_path / "manifest.json", entries)


def test_targets_context_items_and_instances(tmp_path: Path) -> None:
    path = manifest(
        tmp_path,
        [
            {
                "file": "images/dessert/1.png",
                "dish": "dessert",
                "items": {"Brownies": "skewer", "banana": "skewer", "chocolate sauce": "dip"},
            },
            {"file": "images/mix/2.png", "dish": "mix", "items": {"shrimp": None, "noodles": None}},
            {
                "file": "images/pasta/3.png",
                "dish": "pasta",
                "items": {"fettucine": "twirl"},
                "split": "test",
            },
        ],
    )
    loaded = load_manifest(path, CATALOG)
    assert [i.instance_id for i in loaded.instances] == [
        "dessert/1.png#brownie",
        "dessert/1.png#banana",
        "pasta/3.png#fettuccine",
    ]
    first = loaded.images[0]
    assert [t.label for t in first.targets] == ["brownie", "banana"]
    assert [(i.label, i.action) for i in first.items][-1] == ("chocolate sauce", "dip")
    assert loaded.context_items == {
        "chocolate sauce (dip)": 1,
        "shrimp (None)": 1,
        "noodles (None)": 1,
    }
    assert loaded.images_without_targets == ("images/mix/2.png",)
    assert [i.split for i in loaded.images] == ["calibration", "test"]
    assert first.path == (tmp_path / "images/dessert/1.png").resolve()


def test_test_dish_option_and_split_conflicts(tmp_path: Path) -> None:
    entries = [
        {"file": "a.png", "dish": "soup", "items": {"oatmeal": "scoop"}},
        {"file": "b.png", "dish": "soup", "items": {"oatmeal": "scoop"}},
    ]
    path = manifest(tmp_path, entries)
    assert {i.split for i in load_manifest(path, CATALOG, ["soup"]).images} == {"test"}
    with pytest.raises(BiteaskInputError) as info:
        load_manifest(path, CATALOG, ["salad"])
    assert "--test-dish salad" in str(info.value) and "soup" in str(info.value)
    entries[1]["split"] = "test"
    path = manifest(tmp_path, entries)
    with pytest.raises(BiteaskInputError) as info:
        load_manifest(path, CATALOG)
    assert "entry 1 (b.png)" in str(info.value) and "a dish has one split" in str(info.value)


@pytest.mark.parametrize(
    ("entry", "problem"),
    [
        (
            {"file": "x.png", "dish": "d", "items": {"dragonfruit": "skewer"}},
            "entry 0 (x.png): items.dragonfruit: unknown food 'dragonfruit'",
        ),
        (
            {"file": "x.png", "dish": "d", "items": {"banana": "skewer"}, "split": "train"},
            # The one validation-error formatter: "field `NAME`: PROBLEM".
            "entry 0 (x.png): field `split`: must be one of ('calibration', 'test'), got 'train'",
        ),
        ({"file": "x.png", "dish": "", "items": {"banana": "skewer"}}, "field `dish`"),
        ({"file": "x.png", "dish": "d", "items": []}, "field `items`"),
        ({"dish": "d", "items": {"banana": "skewer"}}, "field `file`"),
        ({"file": "x.png", "dish": 3, "items": {"banana": "skewer"}}, "field `dish`"),
    ],
)
def test_bad_entries_are_named(tmp_path: Path, entry: dict[str, Any], problem: str) -> None:
    make_png(tmp_path / "x.png")
    path = write_manifest(tmp_path / "m.json", [entry])
    with pytest.raises(BiteaskInputError) as info:
        load_manifest(path, CATALOG)
    assert problem in str(info.value)


def test_missing_image_bad_json_and_nothing_to_record(tmp_path: Path) -> None:
    path = write_manifest(
        tmp_path / "m.json", [{"file": "nope.png", "dish": "d", "items": {"banana": "skewer"}}]
    )
    with pytest.raises(BiteaskInputError) as info:
        load_manifest(path, CATALOG)
    assert "entry 0 (nope.png): file" in str(info.value)
    bad = tmp_path / "bad.json"
    bad.write_text('[{"file": "a.png",\n "dish": }]')
    with pytest.raises(BiteaskInputError) as info:
        load_manifest(bad, CATALOG)
    assert f"{bad}:2" in str(info.value)
    make_png(tmp_path / "c.png")
    ctx = write_manifest(
        tmp_path / "ctx.json", [{"file": "c.png", "dish": "d", "items": {"banana": None}}]
    )
    with pytest.raises(BiteaskInputError) as info:
        load_manifest(ctx, CATALOG)
    assert "nothing to record" in str(info.value)


@pytest.mark.skipif(not FLAIR.is_dir(), reason=FLAIR_MISSING)
def test_flair_manifest() -> None:
    loaded = load_manifest(FLAIR / "manifest.json", CATALOG, ["noodles"])
    # 97 images; the 5 identification plates have no actions, so no targets.
    assert len(loaded.images) == 92 and len(loaded.images_without_targets) == 5
    # Targets per dish (10 images each, some plates partly eaten): dessert 10×2,
    # fettuccine/chicken/broccoli 9×3 + 1, mashed/sausage 8×2 + 2, oatmeal/strawberry
    # 8×2 + 2, spaghetti/meatballs 10×2; noodles: 42 plates with one target.
    assert len(loaded.instances) == 20 + 28 + 18 + 18 + 20 + 42
    assert loaded.context_items["chocolate sauce (dip)"] == 10
    assert {i.split for i in loaded.images if i.dish == "noodles"} == {"test"}
