"""docs/python.md's code runs as printed: the bot learns in Python and plays a live session of
`territory serve` over the WebSocket protocol; the package's decoder is docs/protocol.md's."""

import inspect
import json
import os
import pathlib
import re
import shlex
import subprocess
import sys
import urllib.request

import territory_env
from territory_env import protocol

DOCS = pathlib.Path(__file__).resolve().parents[2] / "docs"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def start_the_page_s_server(section: str, territory: str, tmp_path):
    """The page's own `territory serve` command, with this build's binary, a free port and a
    throwaway data directory in place of its `--bind` and `--data`; answers the process and
    its base URL."""
    command = next(b for b in re.findall(r"```sh\n(.*?)```", section, flags=re.S) if "territory serve" in b)
    argv = shlex.split(command.strip())
    assert argv[:2] == ["territory", "serve"], argv
    argv[0] = territory
    argv[argv.index("--bind") + 1] = "127.0.0.1:0"
    argv[argv.index("--data") + 1] = str(tmp_path / "data")
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env={**os.environ, "RUST_LOG": "warn"})
    line = proc.stdout.readline().strip()
    prefix = "territory listening on "
    assert line.startswith(prefix), f"not a ready line: {line!r}"
    return proc, line[len(prefix):]


def test_the_bot_of_docs_python_md_learns_and_plays_a_live_session(territory, tmp_path):
    page = (DOCS / "python.md").read_text()
    section = page.split("## A policy learned in Python, playing on the server", 1)[1].split("\n## ", 1)[0]
    blocks = python_blocks(section)
    assert len(blocks) == 2, "the learning and the bot"
    script = tmp_path / "bot.py"
    script.write_text("\n".join(blocks))
    proc, server = start_the_page_s_server(section, territory, tmp_path)
    try:
        run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                             env={**os.environ, "TERRITORY_URL": server}, cwd=tmp_path)
        assert run.returncode == 0, run.stderr
        m = re.fullmatch(r"(captured|reached|timeout) at payoff (\d+\.\d\d); optimal play: (\d+\.\d\d)\n", run.stdout)
        assert m, run.stdout
        # The session's game is from the paper's test start: optimal play there is 5.17.
        assert m.group(3) == "5.17"
        # The server stored the bot's game, with the payoff the bot was told.
        games = json.load(urllib.request.urlopen(f"{server}/api/games"))
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0
    mine = [g for g in games if f"{g['payoff']:.2f}" == m.group(2) and g["outcome"] == m.group(1)]
    assert mine, games
    assert [p["controller"] for p in mine[0]["players"]] == ["apollonius", "apollonius", "human"]


def test_the_other_code_of_docs_python_md_runs_as_printed(tmp_path):
    page = (DOCS / "python.md").read_text()
    head = page.split("## A policy learned in Python, playing on the server", 1)[0]
    blocks = python_blocks(head)
    assert len(blocks) >= 4, "PettingZoo, Gymnasium, VecEnv, SB3"
    for i, block in enumerate(blocks):
        run = subprocess.run([sys.executable, "-c", block], capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert run.returncode == 0, f"block {i}:\n{block}\n{run.stderr}"


def test_the_source_folder_says_it_has_no_extension(tmp_path):
    # Python run from python/ imports the source folder, not the installed package.
    src = pathlib.Path(territory_env.__file__).parent
    copy = tmp_path / "territory_env"
    copy.mkdir()
    for f in src.glob("*.py"):
        (copy / f.name).write_text(f.read_text())
    run = subprocess.run([sys.executable, "-c", "import territory_env"], capture_output=True, text=True,
                         cwd=tmp_path)
    assert run.returncode != 0
    assert "extension (_core) is not in" in run.stderr and "Run Python from another folder" in run.stderr


def test_the_package_s_decoder_is_docs_protocol_md_s():
    page = (DOCS / "protocol.md").read_text()
    printed = next(b for b in python_blocks(page) if "def decode_state" in b)
    printed = printed[printed.index("def decode_state"):]
    assert inspect.getsource(protocol.decode_state).strip() == printed.strip()


def test_the_status_byte_of_docs_protocol_md_is_the_package_s():
    # `STATUSES` comes from the extension (proto's `SessionStatus`, in its order); the byte's
    # table is docs/protocol.md's.
    page = (DOCS / "protocol.md").read_text()
    table = re.search(r"status: (\d \w+(?:, \d \w+)*)", page).group(1)
    codes = {w: int(c) for c, w in (entry.split() for entry in table.split(", "))}
    assert codes == {w: i for i, w in enumerate(protocol.STATUSES)}


def test_the_server_binary_does_not_link_pyo3(territory):
    # Line tables name every crate compiled in: the server's binary names rayon's sources
    # (it links rayon) and never PyO3's, which the package's extension does.
    server = pathlib.Path(territory).read_bytes()
    assert re.search(rb"/rayon-core-[0-9.]+/", server)
    assert not re.search(rb"/pyo3-[0-9.]+/", server)
    # One build for every CPython from 3.10 on: the stable ABI's extension.
    assert territory_env._core.__file__.endswith(".abi3.so"), territory_env._core.__file__
    extension = pathlib.Path(territory_env._core.__file__).read_bytes()
    assert re.search(rb"/pyo3-[0-9.]+/", extension)
