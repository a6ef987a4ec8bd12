"""The graph descriptions (ballplate_bringup.graphs) against what each graph is, worked out by hand
from the nodes' code (who subscribes and publishes what) and from the rules the scripts typed
before the descriptions existed (scripts/sim.sh at a7c0d4e: readers=3/4, the gate's list)."""

from __future__ import annotations

import shlex
import subprocess

import pytest

from ballplate_bringup import graph_cli, graphs
from ballplate_common.param_check import load_registry

OUT = '/runs/one'

#: the recorder's start gate as sim.sh typed it (lockstep adds /clock, the open loop the estimates)
GATE_BEFORE = [
    '/plate/effort_command',
    '/controller/x/internals',
    '/controller/y/internals',
    '/reference/x',
    '/reference/y',
    '/ball/state',
]


def waits(graph):
    """The simulator's wait lists, the YAML quotes of their entries checked and dropped."""
    sim = graph.node('sim').params
    lists = [sim.get('wait_for.readers'), sim.get('wait_for.writers')]
    for value in lists:
        inner = value.strip('[]')
        assert inner == '' or all(e.startswith('"') and e.endswith('"') for e in inner.split(',')), value
    return tuple(value.replace('"', '') for value in lists)


def lists(**kw):
    """A sim graph with the wait lists emitted (the simulator's newer parameters)."""
    return graphs.sim_graph(OUT, wait_lists=True, **kw)


def test_the_lockstep_sim_graph():
    g = graphs.sim_graph(OUT, scenario='stabilize', controller='afl', seed=3, duration='3', wait_lists=False)
    assert g.names == ('recorder', 'reference', 'controller_x', 'controller_y', 'sim') and g.lead == 'sim'
    assert g.duration == '3.0'
    # joint_states: both controllers and the recorder (sim.sh's readers=3)
    assert sorted(g.readers('plate/joint_states')) == ['controller_x', 'controller_y', 'recorder']
    assert g.node('sim').params['wait_for_subscribers'] == '3'
    assert g.node('sim').params['time_mode'] == 'lockstep' and g.node('sim').params['profile'] == 'paper'
    # every node but the simulator on sim time, so each reads /clock: reference, controllers, recorder
    assert sorted(g.readers('/clock')) == ['controller_x', 'controller_y', 'recorder', 'reference']
    assert [g.sim_time(n) for n in g.nodes] == [True, True, True, True, False]
    rec = g.node('recorder').params
    assert rec['run_metadata'] == '[scenario=stabilize,controller=afl,profile=ideal,seed=3]'
    assert rec['graph.expected_nodes'] == '[recorder,reference,controller_x,controller_y,sim]'
    assert 'topics' not in rec  # nothing left out: it records what it discovers
    gate = rec['start_gate.after'].strip('[]').split(',')
    # the gate sim.sh typed, and the simulator's truth (its writer is always there)
    assert sorted(gate) == sorted(GATE_BEFORE + ['/clock', '/ground_truth/ball/state'])
    assert rec['start_gate.topic'] == '/plate/joint_states'
    c = g.node('controller_y')
    assert c.node_name == 'controller_y' and c.params == {'axis': "'y'", 'mode': 'afl', 'seed': '3'}


def test_the_lockstep_sim_graph_wait_lists():
    readers, writers = waits(lists(scenario='stabilize'))
    # /clock: reference, controllers, recorder; joint_states and ball/state: controllers and the
    # recorder; the truth: the recorder. The commands: one writer per axis.
    assert readers == '[/clock:4,plate/joint_states:3,ball/state:3,ground_truth/ball/state:1]'
    assert writers == '[plate/effort_command:2]'
    assert 'wait_for_subscribers' not in lists().node('sim').params


def legacy_needs(kw):
    """What the simulator waited for before the lists (sim_node at a7c0d4e, _graph_ready), with
    sim.sh's wait_for_subscribers R = 3, or 4 with the vision node: {(kind, topic): count}."""
    camera, lockstep = kw.get('camera', ''), not kw.get('realtime', False)
    r = 4 if camera else 3
    needs = {('r', 'plate/joint_states'): r, ('w', 'plate/effort_command'): 2}
    if camera != 'loop':  # it publishes ball/state; the open-loop vision node is no reader
        needs[('r', 'ball/state')] = r - (1 if camera else 0)
    if lockstep:
        needs[('r', '/clock')] = r
    if camera or kw.get('profile') == 'hardware':  # ball/state is not the truth (R > 2: a recorder)
        needs[('r', 'ground_truth/ball/state')] = 1
    if camera and lockstep:  # the estimates release the samples
        needs[('r', 'camera/image_raw')] = 1
        needs[('w', 'ball/state' if camera == 'loop' else 'vision/ball/state')] = 1
    return needs


@pytest.mark.parametrize(
    'kw',
    [
        dict(),
        dict(realtime=True),
        dict(profile='hardware'),
        dict(camera='loop'),
        dict(camera='loop', realtime=True),
        dict(camera='open-loop'),
        dict(camera='open-loop', realtime=True),
    ],
)
def test_the_lists_hold_at_least_what_the_simulator_waited_for(kw):
    readers, writers = waits(lists(**kw))
    derived = {
        (kind, e.rsplit(':', 1)[0]): int(e.rsplit(':', 1)[1])
        for kind, value in (('r', readers), ('w', writers))
        for e in value.strip('[]').split(',')
        if e
    }
    for need, count in legacy_needs(kw).items():
        assert derived.get(need, 0) >= count, (need, derived)
    # stricter only where the graph has more: the reference's /clock, the recorder's truth
    stricter = {need: n for need, n in derived.items() if n > legacy_needs(kw).get(need, 0)}
    assert stricter == {
        k: v
        for k, v in {
            ('r', '/clock'): 5 if kw.get('camera') else 4,
            ('r', 'ground_truth/ball/state'): 1,
            ('r', 'camera/image_raw'): 1,
        }.items()
        if k in stricter
    }, stricter


def test_real_time_has_no_clock_anywhere():
    g = lists(realtime=True)
    assert g.readers('/clock') == [] and g.writers('/clock') == []
    assert waits(g) == ('[plate/joint_states:3,ball/state:3,ground_truth/ball/state:1]', '[plate/effort_command:2]')
    gate = g.node('recorder').params['start_gate.after'].strip('[]').split(',')
    assert sorted(gate) == sorted(GATE_BEFORE + ['/ground_truth/ball/state'])  # no /clock: no writer
    assert g.node('sim').params['time_mode'] == 'realtime'
    assert not any(g.sim_time(n) for n in g.nodes)


def test_the_camera_in_the_loop():
    g = graphs.sim_graph(OUT, camera='loop', wait_lists=False)
    assert g.name == 'sim-camera'
    assert g.names == ('recorder', 'reference', 'controller_x', 'controller_y', 'vision', 'sim')
    # joint_states: controllers, recorder and the vision node (the plate angles of eq. 2): readers=4
    assert g.node('sim').params['wait_for_subscribers'] == '4'
    sim = g.node('sim').params
    assert (sim['camera.enable'], sim['publish_ball_state']) == ('true', 'false')
    assert g.writers('ball/state') == ['vision']
    assert g.node('vision').params['image_qos'] == 'reliable'
    readers, writers = waits(lists(camera='loop'))
    # the simulator publishes no ball/state; it waits for the vision node's frames reader and
    # for its estimates (each period's releases the next sample)
    assert readers == '[/clock:5,plate/joint_states:4,ground_truth/ball/state:1,camera/image_raw:1]'
    assert writers == '[plate/effort_command:2,ball/state:1]'
    rec = g.node('recorder').params
    assert rec['run_metadata'].endswith(',camera=virtual]')
    # every topic but the frames (27.7 MB/s)
    assert rec['topics'] == (
        '[/clock,/plate/joint_states,/plate/effort_command,/ball/state,/ground_truth/ball/state,'
        '/reference/x,/reference/y,/reference/goal,/controller/x/internals,'
        '/controller/y/internals,/camera/camera_info,/diagnostics]'
    )


def test_recorded_frames_have_a_second_reader():
    g = lists(camera='loop', record_images=True)
    assert waits(g)[0] == '[/clock:5,plate/joint_states:4,ground_truth/ball/state:1,camera/image_raw:2]'
    rec = g.node('recorder').params
    assert 'topics' not in rec and '/camera/image_raw' in rec['start_gate.after']


def test_the_camera_open_loop():
    g = graphs.sim_graph(OUT, camera='open-loop', camera_config='/cfg/camera.yaml')
    assert g.name == 'camera-open-loop'
    vision = g.node('vision')
    assert vision.remaps == {'ball/state': 'vision/ball/state'}
    assert g.writers('vision/ball/state') == ['vision'] and g.writers('ball/state') == ['sim']
    # the vision node reads joint_states but not ball/state (sim_node's "readers - 1 if vision")
    assert 'vision' in g.readers('plate/joint_states') and 'vision' not in g.readers('ball/state')
    sim = g.node('sim').params
    assert sim['camera.pace_with_vision'] == 'true' and 'publish_ball_state' not in sim
    assert sim['camera.config'] == vision.params['camera_config'] == '/cfg/camera.yaml'
    readers, writers = waits(lists(camera='open-loop'))
    assert readers == '[/clock:5,plate/joint_states:4,ball/state:3,ground_truth/ball/state:1,camera/image_raw:1]'
    assert writers == '[plate/effort_command:2,vision/ball/state:1]'
    gate = g.node('recorder').params['start_gate.after'].strip('[]').split(',')
    assert sorted(gate) == sorted(GATE_BEFORE + ['/clock', '/vision/ball/state', '/ground_truth/ball/state'])
    assert g.node('recorder').params['run_metadata'].endswith(',camera=virtual-open-loop]')


def test_the_camera_open_loop_in_real_time_waits_for_no_estimate():
    g = lists(camera='open-loop', realtime=True)
    assert 'camera.pace_with_vision' not in g.node('sim').params
    assert g.node('vision').params['image_qos'] == 'sensor_data'
    assert waits(g) == (
        '[plate/joint_states:4,ball/state:3,ground_truth/ball/state:1,camera/image_raw:1]',
        '[plate/effort_command:2]',
    )


def test_the_emulated_hardware_graph():
    g = graphs.hw_graph(
        OUT,
        scenario='circle-slow',
        seed=1,
        emulated=True,
        profile='hardware',
        params='/rig.yaml',
        driver_config='/inst/driver.yaml',
    )
    assert g.names == ('recorder', 'reference', 'controller_x', 'controller_y', 'emulated_plant', 'driver')
    assert g.lead == '' and g.duration == '30.0'
    plant = g.node('emulated_plant').params
    assert plant == {
        'port_link': f'{OUT}/ttyXM430',
        'register_report': f'{OUT}/emulator_registers.json',
        'profile': 'hardware',
        'seed': '1',
    }
    # the hardware profile's camera has noise and 15 ms of delay: the plant publishes the truth too
    assert g.writers('ground_truth/ball/state') == ['emulated_plant']
    driver = g.node('driver')
    # no common arguments: the user's file must come after driver.yaml and before the port
    assert g.argv(driver) == [
        '--ros-args',
        '-p',
        'use_sim_time:=false',
        '--params-file',
        '/inst/driver.yaml',
        '--params-file',
        '/rig.yaml',
        '--params-file',
        f'{OUT}/driver_port.yaml',
    ]
    assert g.argv(g.node('reference')) == [
        '--ros-args',
        '-p',
        'use_sim_time:=false',
        '--params-file',
        '/rig.yaml',
        '-p',
        'scenario:=circle-slow',
    ]
    assert dict(g.files) == {
        f'{OUT}/driver_port.yaml': (
            f'ballplate_driver:\n  ros__parameters:\n    port: "{OUT}/ttyXM430"\n'
            '    usb_latency_ms: 16.0\n    max_consecutive_errors: 10\n'
        )
    }
    rec = g.node('recorder').params
    assert rec['run_metadata'] == '[scenario=circle-slow,controller=aflnn,profile=emulated-hardware,seed=1]'
    assert (
        rec['graph.expected_nodes'] == '[recorder,reference,controller_x,controller_y,emulated_plant,ballplate_driver]'
    )
    assert 'start_gate.after' not in rec and 'topics' not in rec  # no gate, everything recorded
    assert not any(g.sim_time(n) for n in g.nodes)
    ideal = graphs.hw_graph(OUT, emulated=True)
    assert ideal.node('emulated_plant').params['profile'] == 'paper' and ideal.writers('ground_truth/ball/state') == []


def test_the_hardware_graph():
    g = graphs.hw_graph(OUT, port='/dev/ttyUSB3', camera_device='2')
    assert g.names == ('recorder', 'reference', 'controller_x', 'controller_y', 'vision', 'driver')
    assert g.node('vision').params == {'input': 'v4l2', 'device': '2'}
    assert g.readers('camera/image_raw') == []  # V4L2: no frames topic
    assert g.node('driver').params_files == (f'{OUT}/driver_port.yaml',)
    assert (
        dict(g.files)[f'{OUT}/driver_port.yaml'] == 'ballplate_driver:\n  ros__parameters:\n    port: "/dev/ttyUSB3"\n'
    )
    assert g.writers('plate/joint_states') == ['driver'] and g.readers('plate/effort_command') == ['recorder', 'driver']
    with pytest.raises(graphs.GraphError, match='--profile chooses the simulated plate of --emulated'):
        graphs.hw_graph(OUT, profile='hardware')


def test_no_census_on_request():
    assert 'graph.expected_nodes' not in graphs.sim_graph(OUT, census=False).node('recorder').params


@pytest.mark.parametrize(
    'kw, message',
    [
        (
            dict(scenario='spiral'),
            "unknown scenario 'spiral' (stabilize, circle, circle-slow, figure8, square, wander, excite)",
        ),
        (dict(controller='pid'), "unknown controller 'pid' (afl, aflnn, adaptive)"),
        (dict(profile='real'), "unknown profile 'real' (ideal, hardware)"),
        (dict(camera_config='/c.yaml'), '--camera-config needs --camera'),
        (dict(record_images=True), '--record-images needs --camera'),
        (dict(duration='3s'), '--duration must be a number of seconds'),
    ],
)
def test_bad_choices_name_the_choices(kw, message):
    with pytest.raises(graphs.GraphError) as err:
        graphs.sim_graph(OUT, **kw)
    assert str(err.value) == message


def test_durations_are_ros_doubles():
    # the scenario's length (stabilize: 10 s, circle-slow: 30 s) unless given; a decimal point always
    assert graphs.sim_graph(OUT, scenario='stabilize').node('sim').params['duration'] == '10.0'
    assert graphs.hw_graph(OUT, scenario='circle-slow').duration == '30.0'
    assert graphs.sim_graph(OUT, duration='2.50').duration == '2.50'


#: every trajectory option of every scenario, as graph_cli passes them
TRAJECTORIES = [
    ('stabilize', {'target': (0.05, -0.02), 'transition_s': 1.5}),
    ('circle', {'radius': 0.04, 'omega': 3.0}),
    ('figure8', {'size': 0.05, 'omega': 1.5}),
    ('square', {'side': 0.1, 'period': 6.0}),
]

SHAPES = [
    dict(),
    dict(realtime=True),
    dict(profile='hardware'),
    dict(camera='loop'),
    dict(camera='open-loop', realtime=True),
    dict(camera='open-loop', record_images=True, camera_config='/c.yaml'),
    dict(view='steer'),
    dict(camera='loop', realtime=True, view='watch'),
]


@pytest.mark.parametrize('wait_lists', [False, True])
def test_every_parameter_a_graph_sets_is_declared_by_its_node(wait_lists):
    registry = load_registry()
    if wait_lists and 'wait_for.readers' not in registry['sim']:
        pytest.skip('the simulator does not declare wait_for.readers/writers yet (SIM_WAIT_LISTS stays False)')
    built = [graphs.sim_graph(OUT, params='/p.yaml', wait_lists=wait_lists, **kw) for kw in SHAPES]
    built += [
        graphs.hw_graph(OUT, emulated=True),
        graphs.hw_graph(OUT, emulated=True, profile='hardware'),
        graphs.hw_graph(OUT),
    ]
    built += [graphs.sim_graph(OUT, scenario=name, trajectory=t) for name, t in TRAJECTORIES]
    built += [graphs.hw_graph(OUT, scenario=name, trajectory=t) for name, t in TRAJECTORIES]
    for g in built:
        for node in g.nodes:
            names = {value.split(':=')[0] for flag, value in g.arguments(node) if flag == '-p'}
            assert names <= registry[node.executable], (g.name, node.name, names - registry[node.executable])


def test_the_wait_lists_are_on_only_where_the_simulator_declares_them():
    # the simulator refuses an undeclared parameter (exit 2): every run would fail
    if graphs.SIM_WAIT_LISTS:
        assert {'wait_for.readers', 'wait_for.writers'} <= load_registry()['sim']


def test_the_table_survives_bash():
    """What bash rebuilds from a table line (supervise.sh's eval) is the graph's very argv, also
    for a directory with spaces, quotes and glob characters."""
    out = "/tmp/it's a run [1]*"
    g = graphs.sim_graph(out, camera='loop', params=f'{out}/p.yaml')
    lines = graphs.table(g, shlex.quote)
    assert [line.split('|', 4)[:4] for line in lines] == [[n.name, n.package, n.executable, ''] for n in g.nodes]
    script = (
        'while IFS="|" read -r name pkg exe dds args; do eval "argv=($args)"; printf "%s\\0" "$name" "${argv[@]}"; '
        'printf "\\n\\0"; done'
    )
    done = subprocess.run(
        ['bash', '-c', script], input='\n'.join(lines) + '\n', capture_output=True, text=True, cwd='/', check=True
    )
    rebuilt = [chunk.strip('\0').split('\0') for chunk in done.stdout.split('\n\0') if chunk.strip('\0')]
    assert rebuilt == [[n.name] + g.argv(n) for n in g.nodes]
    assert f'output:={out}/run.mcap' in rebuilt[0] and "axis:='x'" in rebuilt[2]


# ----------------------------------------------------------------------------- the CLI
def cli(capsys, *argv):
    code = graph_cli.main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_cli_errors_are_one_line_and_exit_2(capsys, tmp_path):
    for argv, message in [
        (
            ['sim', '--scenario', 'spiral'],
            "sim.sh: error: unknown scenario 'spiral' "
            '(stabilize, circle, circle-slow, figure8, square, wander, excite)',
        ),
        (['hw', '--emulated', '--controller', 'pid'], "hw.sh: error: unknown controller 'pid' (afl, aflnn, adaptive)"),
        (['sim', '--seed', '-1'], 'sim.sh: error: --seed must be a non-negative integer'),
        (['sim', '--frobnicate'], "sim.sh: error: unknown option '--frobnicate' (sim.sh --help lists them)"),
        (
            ['sim', '--params', str(tmp_path / 'none.yaml')],
            f"sim.sh: error: parameter file '{tmp_path}/none.yaml' not found",
        ),
        (
            ['sim', '--camera', '--camera-config', 'nowhere.yaml'],
            "sim.sh: error: camera config 'nowhere.yaml' not found",
        ),
        (['hw', '--port', '/nonexistent/ttyUSB9'], "hw.sh: error: serial port '/nonexistent/ttyUSB9' not found"),
        (['hw', '--port', '/dev/null', '--camera-device', '7'], "hw.sh: error: camera device '/dev/video7' not found"),
    ]:
        code, out, err = cli(capsys, *argv, '--out', str(tmp_path / 'run'))
        assert (code, out) == (2, ''), argv
        assert err.startswith(message) and err.count('\n') == 1, (argv, err)
    assert not (tmp_path / 'run').exists()  # nothing created before the options are good


def test_cli_refuses_a_misspelt_params_key(capsys, tmp_path):
    params = tmp_path / 'typo.yaml'
    params.write_text('sim:\n  ros__parameters:\n    duraton: 3.0\n')
    code, out, err = cli(capsys, 'sim', '--params', str(params), '--out', str(tmp_path / 'run'))
    assert code == 2 and out == ''
    assert err.splitlines() == [
        f"param_check: error: {params}: unknown parameter 'duraton' for node sim (did you mean 'duration'?)",
        f"sim.sh: error: '{params}' was not accepted (above); nothing was started",
    ]
    assert not (tmp_path / 'run').exists()


def test_cli_prints_the_facts_and_the_table(capsys, tmp_path):
    out = tmp_path / 'run'
    code, text, err = cli(
        capsys,
        'hw',
        '--emulated',
        '--scenario',
        'stabilize',
        '--duration',
        '5',
        '--out',
        str(out),
        '--port',
        '/dev/ttyUSB1',
    )
    assert code == 0
    assert err == "hw.sh: note: --emulated uses the emulator's pty and no camera; --port/--camera-device are ignored\n"
    lines = text.splitlines()
    facts = _facts(lines)
    assert facts['out'] == [str(out)] and facts['duration'] == ['5.0'] and facts['scenario'] == ['stabilize']
    assert facts['port'] == [f'{out}/ttyXM430'] and facts['emulated'] == ['1'] and facts['dry_run'] == ['0']
    assert facts['title'] == [
        'hardware run (emulated: XM430 emulator on a pty + simulated plate, profile ideal), '
        'stabilize / aflnn, 5.0 s real-time'
    ]
    assert facts['driver_files'][-2:] == ['--params-file', f'{out}/driver_port.yaml']
    assert [line.split('|')[0] for line in lines if not line.startswith('@')] == [
        'recorder',
        'reference',
        'controller_x',
        'controller_y',
        'emulated_plant',
        'driver',
    ]
    assert (out / 'logs').is_dir() and 'ttyXM430' in (out / 'driver_port.yaml').read_text()


@pytest.mark.parametrize(
    'graph, loops',
    [
        (lambda out: graphs.sim_graph(out), []),  # lockstep: the loop waits for every node anyway
        (lambda out: graphs.sim_graph(out, realtime=True), ['sim']),
        (lambda out: graphs.sim_graph(out, realtime=True, camera='loop'), []),  # frames need shared memory
        (lambda out: graphs.hw_graph(out, emulated=True), ['emulated_plant', 'driver']),
        (lambda out: graphs.hw_graph(out, camera_device='/dev/video0'), ['driver']),
        # the viewer runs in the recorder's process, on its profile (its own thread is the idle one;
        # the DDS threads, which hold the shared-memory ports, are the recorder's)
        (lambda out: graphs.sim_graph(out, realtime=True, view='watch'), ['sim']),
        (lambda out: graphs.sim_graph(out, view='steer'), []),
        (lambda out: graphs.sim_graph(out, realtime=True, camera='loop', view='watch'), []),
        (lambda out: graphs.hw_graph(out, emulated=True, view='watch'), ['emulated_plant', 'driver']),
    ],
)
def test_real_time_loops_take_the_profile_without_shared_memory(tmp_path, graph, loops):
    """The plant of a real-time run and the motors' driver run on config/fastdds_loopback_loop.xml
    (no shared memory: a stalled reader there blocks the writer's publish); the table says so."""
    g = graph(str(tmp_path))
    lines = [line for line in graphs.table(g, shlex.quote) if not line.startswith('@')]
    chosen = {line.split('|')[0]: line.split('|')[3] for line in lines}
    assert [name for name, dds in chosen.items() if dds] == loops
    assert all(dds == 'fastdds_loopback_loop.xml' for dds in chosen.values() if dds)


# ----------------------------------------------------------------------------- trajectory options
def test_trajectory_options_are_the_reference_nodes_parameters_and_the_runs_metadata():
    g = graphs.sim_graph(OUT, scenario='stabilize', trajectory={'target': (0.05, -0.02), 'transition_s': 2})
    assert g.node('reference').params == {
        'scenario': 'stabilize',
        'target_x': '0.05',
        'target_y': '-0.02',
        'transition_s': '2.0',  # a ROS double: "2" would be an integer, which the node refuses
    }
    # the target as analyze reads it ("x y"), the other options by name
    meta = g.node('recorder').params['run_metadata']
    assert meta == '[scenario=stabilize,controller=aflnn,profile=ideal,seed=0,target=0.05 -0.02,transition_s=2.0]'
    h = graphs.hw_graph(OUT, emulated=True, scenario='figure8', trajectory={'size': 0.00001, 'omega': 2})
    assert (h.node('reference').params['size'], h.node('reference').params['omega']) == ('0.00001', '2.0')
    assert graphs.sim_graph(OUT).node('reference').params == {'scenario': 'circle'}
    # one order however given: TRAJECTORY_OPTIONS'
    swapped = graphs.sim_graph(OUT, scenario='figure8', trajectory={'size': 0.05, 'omega': 2.0})
    assert list(swapped.node('reference').params) == ['scenario', 'omega', 'size']
    with pytest.raises(graphs.GraphError, match="unknown trajectory option 'speed'"):
        graphs.sim_graph(OUT, trajectory={'speed': 1.0})


def test_cli_passes_the_trajectory_options_to_the_reference_node(capsys, tmp_path):
    code, text, err = cli(
        capsys, 'sim', '--scenario', 'square', '--side', '0.1', '--period', '6', '--out', str(tmp_path)
    )
    assert (code, err) == (0, '')
    (line,) = [line for line in text.splitlines() if line.startswith('reference|')]
    assert line.endswith('-p scenario:=square -p side:=0.1 -p period:=6.0')


def test_cli_trajectory_errors_are_one_line_exit_2_and_start_nothing(capsys, tmp_path):
    for argv, message in [
        (
            ['sim', '--scenario', 'figure8', '--radius', '0.05'],
            'sim.sh: error: scenario figure8 has no trajectory parameter --radius; its parameters: --size, --omega',
        ),
        (
            ['hw', '--emulated', '--scenario', 'square', '--side', '0.4'],
            'hw.sh: error: square trajectory with side=0.4 reaches (|x|, |y|) = (0.2, 0.2) m, '
            'beyond the plate half-width 0.15 m',
        ),
        (
            ['sim', '--scenario', 'stabilize', '--target', '0.1', '-0.2'],
            'sim.sh: error: fixed trajectory with target=(0.1, -0.2) reaches (|x|, |y|) = (0.1, 0.2) m, '
            'beyond the plate half-width 0.15 m',
        ),
        (['sim', '--omega', '60'], 'sim.sh: error: --omega 60 is outside [0, 50]'),
        (['sim', '--scenario', 'square', '--period', '0'], 'sim.sh: error: trajectory parameter period must be > 0'),
        (['sim', '--radius', 'abc'], "sim.sh: error: argument --radius: invalid float value: 'abc'"),
        (['sim', '--target', '0.1'], 'sim.sh: error: argument --target: expected 2 arguments'),
        # the scenario's name first, as before
        (['sim', '--scenario', 'spiral', '--size', '0.05'], "sim.sh: error: unknown scenario 'spiral'"),
    ]:
        code, out, err = cli(capsys, *argv, '--out', str(tmp_path / 'run'))
        assert (code, out) == (2, ''), argv
        assert err.startswith(message) and err.count('\n') == 1, (argv, err)
    assert not (tmp_path / 'run').exists()


@pytest.mark.parametrize('kw', [dict(), dict(realtime=True), dict(camera='loop'), dict(wait_lists=False)])
def test_the_viewer_observes_without_changing_the_graph(kw):
    """--view adds the viewer after the recorder; the simulator does not wait for it (it reads
    best-effort, on demand), the recorder records the same topics, and it serves them all."""
    wait_lists = kw.pop('wait_lists', True)
    plain = graphs.sim_graph(OUT, wait_lists=wait_lists, **kw)
    viewed = graphs.sim_graph(OUT, wait_lists=wait_lists, view='watch', **kw)
    assert viewed.names == ('recorder', 'viewer') + plain.names[1:]
    # the same start condition, the viewer's endpoints not counted in it (it reads joint_states and
    # ball/state: counted, it stood in for a controller not yet subscribed)
    sim_params = dict(viewed.node('sim').params)
    assert sim_params.pop('wait_for.observers') == '[viewer]'
    assert sim_params == plain.node('sim').params
    assert 'wait_for.observers' not in plain.node('sim').params
    rec, rec_plain = viewed.node('recorder').params, plain.node('recorder').params
    assert rec['graph.expected_nodes'] == rec_plain['graph.expected_nodes'].replace('[recorder,', '[recorder,viewer,')
    assert {k: v for k, v in rec.items() if k != 'graph.expected_nodes'} == {
        k: v for k, v in rec_plain.items() if k != 'graph.expected_nodes'
    }
    viewer = viewed.node('viewer')
    served = viewer.params['topics'].strip('[]').split(',')
    assert sorted('/' + t for t in served) == sorted(plain.topics())
    assert all(not t.startswith('/') for t in served)  # relative names
    assert viewer.params['allow_client_publish'] == 'false' and viewer.writes == ()
    assert viewer.params['allow_client_parameters'] == 'false'
    assert not viewed.sim_time(viewer)  # its own steady timers, whatever the graph's time
    # in the recorder's process (one DDS participant: no datagram more per sample): the recorder's
    # own command line, then the viewer's arguments
    assert viewer.host == 'recorder' and [n.name for n in viewed.processes] == list(plain.names)
    lines = {line.split('|')[0]: line.split('|') for line in graphs.table(viewed, shlex.quote)}
    plain_lines = {line.split('|')[0]: line.split('|') for line in graphs.table(plain, shlex.quote)}
    assert 'viewer' not in lines and lines['recorder'][1:3] == ['ballplate_bringup', 'observers']
    words = shlex.split(lines['recorder'][4])
    at = words.index(graphs.GUEST_ARGS)
    assert words[:at] == viewed.argv(viewed.node('recorder'))
    assert words[at + 1 :] == viewed.argv(viewer) and words[at + 1] == '--ros-args'
    assert lines['recorder'][3] == plain_lines['recorder'][3] == ''  # the recorder's DDS profile
    for name in ('recorder', 'sim'):  # the two compared above (the sim: wait_for.observers only)
        del lines[name], plain_lines[name]
    assert lines == plain_lines


def test_observers_split_the_recorders_arguments_from_the_viewers():
    from ballplate_bringup.observers import split_args

    assert split_args(['observers', '--ros-args', '-p', 'a:=1', '--viewer', '--ros-args', '-p', 'port:=0']) == (
        ['observers', '--ros-args', '-p', 'a:=1'],
        ['--ros-args', '-p', 'port:=0'],
    )
    with pytest.raises(ValueError, match='--viewer'):
        split_args(['observers', '--ros-args'])


def test_only_the_recorder_hosts_only_the_viewer():
    from dataclasses import replace

    g = graphs.sim_graph(OUT, view='watch')
    moved = replace(g, nodes=tuple(replace(n, host='sim') if n.name == 'viewer' else n for n in g.nodes))
    with pytest.raises(graphs.GraphError, match='only the recorder hosts'):
        graphs.table(moved, shlex.quote)


def test_only_view_steer_lets_clients_publish():
    viewer = graphs.sim_graph(OUT, realtime=True, view='steer').node('viewer')
    assert viewer.params['allow_client_publish'] == 'true' and viewer.writes == ('reference/goal',)
    assert viewer.params['allow_client_parameters'] == 'true'
    assert graphs.sim_graph(OUT).names[1] != 'viewer'
    with pytest.raises(graphs.GraphError, match='viewer mode'):
        graphs.sim_graph(OUT, view='bogus')


def test_cli_view_options(capsys, tmp_path):
    code, text, _ = cli(capsys, 'sim', '--realtime', '--view-steer', '--out', str(tmp_path / 'r'))
    assert code == 0
    facts = _facts(text.splitlines())
    assert facts['view'] == ['steer'] and facts['title'][0].endswith(', viewer (clients may steer)')
    code, text, _ = cli(capsys, 'sim', '--out', str(tmp_path / 's'))
    assert code == 0 and '@view|' + shlex.quote('') in text.splitlines()


@pytest.mark.parametrize('emulated', [True, False])
def test_hw_view_adds_the_viewer_and_keeps_the_driver_last(emulated):
    plain = graphs.hw_graph(OUT, emulated=emulated)
    viewed = graphs.hw_graph(OUT, emulated=emulated, view='steer')
    assert viewed.names == ('recorder', 'viewer') + plain.names[1:] and viewed.names[-1] == 'driver'
    served = viewed.node('viewer').params['topics'].strip('[]').split(',')
    assert sorted('/' + t for t in served) == sorted(plain.topics())
    assert viewed.node('viewer').params['allow_client_publish'] == 'true'
    assert not viewed.node('viewer').loop  # no real-time profile: it is no part of the loop


def test_cli_hw_view(capsys, tmp_path):
    code, text, _ = cli(capsys, 'hw', '--emulated', '--view', '--out', str(tmp_path / 'h'))
    assert code == 0
    facts = _facts(text.splitlines())
    assert facts['view'] == ['watch'] and facts['title'][0].endswith(', viewer')
    # one process for the recorder and the viewer (ballplate_bringup.observers)
    lines = [line.split('|') for line in text.splitlines() if not line.startswith('@')]
    assert [line[0] for line in lines][:2] == ['recorder', 'reference']
    assert lines[0][1:3] == ['ballplate_bringup', 'observers'] and '--viewer' in shlex.split(lines[0][4])


def _facts(lines) -> dict:
    """The '@NAME|VALUE ...' lines of graph_cli's table, each value split as the shell would."""
    return {line[1:].split('|', 1)[0]: shlex.split(line.split('|', 1)[1]) for line in lines if line.startswith('@')}
