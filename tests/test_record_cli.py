"""`biteask record` on bad input: exit code 2 and one clear line, before any request;
the replay reader on recordings that mix models or are not what they should be."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask import cli as main_cli
from biteask.backends.replay import ReplayBackend
from biteask.cli import record as cli_record
from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog
from biteask.record import RecordState, companion
from chat_server import ScriptedResponder, StubServer, StubState, scripted_choice
from openai_testkit import make_png, run_record, stub, three_plates, truth_of, write_manifest

SMALL = ["-T", "1", "--batch", "1", "--test-dish", "pasta"]


@pytest.fixture
def plates(tmp_path: Path) -> Path:
    return three_plates(tmp_path)


@pytest.fixture
def server(plates: Path) -> Iterator[StubServer]:
    with stub(truth_of(plates), seed=2) as running:
        yield running


def test_out_naming_a_folder_is_a_clear_error(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    folder = tmp_path / "recordings"
    folder.mkdir()
    code, output = run_record(server, plates, folder, *SMALL)
    assert code == cli_record.EXIT_BAD_INPUT
    assert f"error: option --out: {folder} is a folder; name the recording file" in output
    assert "Traceback" not in output and server.state.requests == []
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, output = run_record(server, plates, blocker / "rec.jsonl", *SMALL)
    assert code == cli_record.EXIT_BAD_INPUT and "is a file, not a folder" in output


@pytest.mark.parametrize(
    ("given", "missing"), [("--price-in", "--price-out"), ("--price-out", "--price-in")]
)
def test_one_price_without_the_other_is_an_error(
    server: StubServer, plates: Path, tmp_path: Path, given: str, missing: str
) -> None:
    code, output = run_record(server, plates, tmp_path / "r.jsonl", *SMALL, given, "1.5")
    assert code == cli_record.EXIT_BAD_INPUT
    assert f"option {given}: needs {missing} too" in output and server.state.requests == []


def test_both_prices_set_the_cost(server: StubServer, plates: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.jsonl"
    code, _ = run_record(
        server, plates, out, *SMALL, "--model", "my-vlm", "--price-in", "2", "--price-out", "8"
    )
    assert code == 0
    spent = RecordState.load(companion(out, ".state.json"))
    assert spent is not None
    # US$ 2 per million prompt tokens and 8 per million completion tokens.
    expected = (spent.spent.prompt_tokens * 2 + spent.spent.completion_tokens * 8) / 1e6
    assert spent.spent.cost_usd == pytest.approx(expected, abs=1e-8) and expected > 0


def test_no_test_split_is_said_before_anything_is_spent(plates: Path, tmp_path: Path) -> None:
    with stub(force_status=401) as srv:  # the first request fails: what came before it?
        code, output = run_record(srv, plates, tmp_path / "r.jsonl", "-T", "1", "--batch", "1")
    assert code == cli_record.EXIT_SERVER
    warning = output.index("warning: no image is in the test split")
    assert warning < output.index("error:")
    assert "Name them with --test-dish (dishes: dessert, pasta)" in output


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b'[{"file": "a.png",\n  "dish": }]', "manifest.json:2: is not valid JSON at column 11"),
        (b'[{"file": "caf\xe9.png"}]', "manifest.json: is not UTF-8 text (byte 0xe9 at byte"),
        (b"{}", "must be a non-empty JSON list of image entries"),
    ],
)
def test_manifest_errors_exit_2_naming_file_line_and_column(
    server: StubServer, tmp_path: Path, content: bytes, problem: str
) -> None:
    manifest = tmp_path / "manifest.json"
    manifest.write_bytes(content)
    code, output = run_record(server, manifest, tmp_path / "r.jsonl", *SMALL)
    assert code == cli_record.EXIT_BAD_INPUT and problem in output, output
    assert server.state.requests == []


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b'{"m1": [\n\n {"file": x}]}', "examples.json:3: is not valid JSON at column 11"),
        (b'{"m1": "\xff"}', "examples.json: is not UTF-8 text (byte 0xff"),
    ],
)
def test_examples_errors_name_the_file(
    server: StubServer, plates: Path, tmp_path: Path, content: bytes, problem: str
) -> None:
    examples = tmp_path / "examples.json"
    examples.write_bytes(content)
    code, output = run_record(
        server, plates, tmp_path / "r.jsonl", *SMALL, "--examples", str(examples)
    )
    assert code == cli_record.EXIT_BAD_INPUT and problem in output, output


def test_brackets_in_messages_are_kept(
    server: StubServer, plates: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The SDK missing: the fix names the extra in brackets, which rich would eat as markup.
    monkeypatch.setitem(sys.modules, "openai", None)
    code, output = run_record(server, plates, tmp_path / "r.jsonl", *SMALL)
    assert code == cli_record.EXIT_BAD_INPUT
    assert "pip install 'biteask[openai]'" in output


def test_a_models_bracketed_answer_is_shown_whole(plates: Path, tmp_path: Path) -> None:
    dragon = scripted_choice([[("dragon", 0.9), ("kiwi", 0.1)], [("fruit", 1.0)]])
    skewer = scripted_choice([[("sk", 1.0)], [("ewer", 1.0)]])
    state = StubState(ScriptedResponder(dragon, skewer), style="json_list")
    with StubServer(state) as srv:
        code, output = run_record(srv, plates, tmp_path / "r.jsonl", *SMALL)
    assert code == cli_record.EXIT_SERVER
    assert """The model answered: '["dragonfruit"]'; '["dragonfruit"]'""" in output


def test_the_replay_reader_refuses_a_recording_that_mixes_models(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    first, second = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    assert run_record(server, plates, first, *SMALL)[0] == 0
    assert run_record(server, plates, second, *SMALL, "--model", "gpt-4o-mini")[0] == 0
    ours = first.read_text().splitlines(keepends=True)
    theirs = {_key(line): line for line in second.read_text().splitlines(keepends=True)}
    # Line 3 (an m1 sample: both recordings hold it) is the other model's answer.
    mixed = tmp_path / "mixed.jsonl"
    mixed.write_text("".join([*ours[:2], theirs[_key(ours[2])], *ours[3:]]))
    with pytest.raises(BiteaskInputError) as info:
        ReplayBackend(mixed, default_catalog())
    assert info.value.where == f"{mixed}:3"
    assert (
        "was recorded with openai model 'gpt-4o-mini', but line 1 with openai model 'gpt-4o'"
        in info.value.problem
    )
    result = CliRunner().invoke(main_cli.app, ["reproduce", "--backend", f"replay:{mixed}"])
    assert result.exit_code == 2 and "mixed.jsonl:3" in " ".join(result.output.split())


def _key(line: str) -> str:
    sample = json.loads(line)
    return json.dumps(
        [sample[k] for k in ("instance", "module", "purpose", "trial", "input_label")]
    )


def test_the_replay_reader_refuses_a_recording_that_mixes_backends(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    assert run_record(server, plates, out, *SMALL)[0] == 0
    lines = out.read_text().splitlines(keepends=True)
    changed = json.loads(lines[2])
    changed["backend"] = "simulated"
    lines[2] = json.dumps(changed) + "\n"
    out.write_text("".join(lines))
    with pytest.raises(BiteaskInputError) as info:
        ReplayBackend(out, default_catalog())
    assert info.value.where == f"{out}:3" and "simulated model 'gpt-4o'" in info.value.problem
    # The recorder refuses to resume it as well.
    code, output = run_record(server, plates, out, *SMALL)
    assert code == cli_record.EXIT_BAD_INPUT and "was recorded with simulated model" in output


def test_recording_json_and_utf8_errors_name_file_line_and_column(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    assert run_record(server, plates, out, *SMALL)[0] == 0
    lines = out.read_bytes().splitlines(keepends=True)
    broken = tmp_path / "broken.jsonl"
    broken.write_bytes(b"".join([*lines[:2], b'{"schema": "biteask.recording/1", x}\n']))
    with pytest.raises(BiteaskInputError) as info:
        ReplayBackend(broken, default_catalog())
    assert str(info.value).startswith(f"{broken}:3: is not valid JSON at column 35")
    latin = tmp_path / "latin.jsonl"
    latin.write_bytes(lines[0] + lines[1].replace(b'"dessert"', b'"dess\xe9rt"'))
    with pytest.raises(BiteaskInputError) as info:
        ReplayBackend(latin, default_catalog())
    assert info.value.where == str(latin) and "is not UTF-8 text (byte 0xe9" in info.value.problem
    assert "line 2" in info.value.problem


def test_a_manifest_image_that_is_a_folder_or_missing_exits_2(
    server: StubServer, tmp_path: Path
) -> None:
    make_png(tmp_path / "a.png")
    manifest = write_manifest(
        tmp_path / "m.json", [{"file": "nope.png", "dish": "d", "items": {"banana": "skewer"}}]
    )
    code, output = run_record(server, manifest, tmp_path / "r.jsonl", *SMALL[:4])
    assert code == cli_record.EXIT_BAD_INPUT and "entry 0 (nope.png): file" in output
