"""docs/parameters.md is what the nodes declare (tools/gen_param_docs.py), so it cannot drift."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ballplate_common.testing import graph_env

REPO = Path(__file__).resolve().parents[1]
GEN = REPO / 'tools' / 'gen_param_docs.py'
DOC = REPO / 'docs' / 'parameters.md'


def load_generator():
    spec = importlib.util.spec_from_file_location('gen_param_docs', GEN)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope='module')
def declared() -> dict:
    """Every node's parameters, collected by instantiating the nodes in a child process."""
    env = graph_env()  # a claimed domain, not a random one a running graph may hold
    proc = subprocess.run([sys.executable, str(GEN), '--json'], env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def sections(text: str) -> dict:
    out, current = {}, None
    for line in text.splitlines():
        m = re.match(r'^## `([^`]+)`', line)
        if m:
            current = m.group(1)
            out[current] = []
        elif current and line.startswith('| `'):
            out[current].append(line.split('`')[1])
    return out


def test_every_declared_parameter_is_documented_under_its_node(declared):
    documented = sections(DOC.read_text())
    nodes = {node: info for node, info in declared.items() if node not in load_generator().REGISTRY_ONLY}
    assert set(nodes) <= set(documented), 'a node has no section: run tools/gen_param_docs.py'
    for node, info in nodes.items():
        missing = sorted(set(info['parameters']) - set(documented[node]))
        assert not missing, f'{node}: undocumented {missing}: run python tools/gen_param_docs.py'
        stale = sorted(set(documented[node]) - set(info['parameters']))
        assert not stale, f'{node}: documented but no longer declared {stale}'
    # a sample against the source: the controller's mode and the recorder's required output
    assert declared['controller']['parameters']['mode']['default'] == 'aflnn'
    assert declared['recorder']['parameters']['output']['required'] is True
    assert declared['sim']['parameters']['dt']['range'] == '[1e-05, 0.01]'


def test_the_document_is_exactly_what_the_generator_writes(declared):
    assert DOC.read_text() == load_generator().render(declared), (
        'docs/parameters.md is stale: run python tools/gen_param_docs.py'
    )


def test_every_console_script_is_a_documented_node_or_a_known_tool():
    gen = load_generator()
    scripts = set()
    for setup in (REPO / 'ballplate_ws' / 'src').glob('*/setup.py'):
        scripts |= set(re.findall(r"'(\w+) = [\w.]+:main'", setup.read_text()))
    unknown = scripts - set(gen.NODES) - gen.NOT_NODES
    assert not unknown, f'console scripts neither in NODES nor NOT_NODES of {GEN.name}: {unknown}'


def test_the_parameter_registry_is_exactly_what_the_generator_writes(declared):
    # rosutil.run_node and ballplate_common.param_check take a name missing here for a misspelling
    gen = load_generator()
    assert set(declared) == set(gen.NODES) | set(gen.REGISTRY_ONLY)
    assert gen.REGISTRY.read_text() == gen.render_registry(declared), (
        f'{gen.REGISTRY.name} is stale: run python tools/gen_param_docs.py'
    )
