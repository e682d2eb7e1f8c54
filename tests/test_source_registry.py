"""The one source registry (imutrack.drivers.open_source) and the one set of URL option rules.

Every scheme reads its query through drivers.url.SourceUrl.options, so a rule broken in the
same way gives the same error (after the quoted URL) whatever the scheme.
"""

import subprocess
import sys

import pytest

from imutrack.drivers import known_schemes, open_source, register_scheme, registry, replay, serial_source
from imutrack.drivers.logs import CsvLogWriter
from imutrack.drivers.phone import phyphox, sensorlogger, sensorserver
from imutrack.drivers.url import SourceUrl
from imutrack.orientation.sample import Sample, Vec3
from imutrack.simulator import source as sim_source
from imutrack.simulator.source import SimSource
from support import url_problem


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("registry") / "log.csv"
    with CsvLogWriter(path, ("gyr",), {"rate_hz": 100}) as writer:
        for k in range(3):
            writer.write(Sample(0.01 * k, Vec3(k, 0, 0)))
    return path


#: scheme -> (a good URL without options, the module declaring its options, a number option (> 0)).
SCHEMES = {
    "sim": ("sim:static", sim_source, "rate"),
    "serial": ("serial:///dev/ttyUSB0", serial_source, "rate"),
    "replay": (None, replay, "speed"),
    "sensorserver": ("sensorserver://127.0.0.1:9", sensorserver, "max_age"),
    "phyphox": ("phyphox://127.0.0.1:9", phyphox, "max_age"),
    "sensorlogger": ("sensorlogger:", sensorlogger, "max_age"),
}
#: The schemes with a boolean option, and that option.
BOOLEANS = {"replay": ("loop", lambda s: s.loop), "sensorlogger": ("standardised", lambda s: s.standardised)}


def base(scheme, log_file):
    url = SCHEMES[scheme][0]
    return f"replay:{log_file}" if url is None else url


def test_every_scheme_is_known_and_opens(log_file):
    assert set(SCHEMES) <= set(known_schemes())
    for scheme in SCHEMES:
        source = open_source(base(scheme, log_file))
        assert source.kind == scheme


@pytest.mark.parametrize("scheme", SCHEMES)
def test_a_duplicate_option_is_the_same_error_everywhere(scheme, log_file):
    number = SCHEMES[scheme][2]
    assert url_problem(f"{base(scheme, log_file)}?{number}=2&{number}=2") == f"option {number!r} given twice"


@pytest.mark.parametrize("scheme", SCHEMES)
def test_an_unknown_option_names_the_valid_ones_everywhere(scheme, log_file):
    valid = ", ".join(option.name for option in SCHEMES[scheme][1].URL_OPTIONS)
    assert url_problem(f"{base(scheme, log_file)}?bogus=1") == f"unknown option 'bogus' (valid: {valid})"


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("bad", ["abc", "0", "-1", "nan", "inf", ""])
def test_a_bad_number_is_the_same_error_everywhere(scheme, bad, log_file):
    number = SCHEMES[scheme][2]
    words = " or 'max'" if number == "speed" else ""
    bound = " and <= 10000" if scheme == "sim" else ""  # the simulator's rate, Hz (simulator.source.MAX_RATE_HZ)
    expected = f"{number} must be a number > 0{bound}{words}, got {bad!r}"
    assert url_problem(f"{base(scheme, log_file)}?{number}={bad}") == expected


@pytest.mark.parametrize("scheme", BOOLEANS)
def test_one_boolean_vocabulary_everywhere(scheme, log_file):
    option, read = BOOLEANS[scheme]
    for words, value in ((("true", "1", "yes", "on", "TRUE", "On"), True), (("false", "0", "no", "off", "No"), False)):
        for word in words:
            assert read(open_source(f"{base(scheme, log_file)}?{option}={word}")) is value
    for bad in ("maybe", "2", "", "y"):
        assert url_problem(f"{base(scheme, log_file)}?{option}={bad}") == (
            f"{option} must be true or false (or 1/0, yes/no, on/off), got {bad!r}")


def test_an_unknown_scheme_names_the_known_ones():
    message = url_problem("nope:thing?x=1")
    assert message == f"unknown source kind 'nope'; known: {', '.join(known_schemes())}"
    for scheme in SCHEMES:
        assert scheme in message
    assert url_problem("").startswith("unknown source kind ''")


def test_splitting_a_url():
    url = SourceUrl.parse("  Replay://data/run%201.csv?speed=2&loop=a%26b  ")
    assert url.text == "Replay://data/run%201.csv?speed=2&loop=a%26b"  # as given, white space stripped
    assert (url.scheme, url.target) == ("replay", "data/run 1.csv")
    assert url.query == (("speed", "2"), ("loop", "a&b"))
    assert SourceUrl.parse("sim?rate=5") == SourceUrl("sim?rate=5", "sim", "", (("rate", "5"),))
    assert SourceUrl.parse("serial:///dev/ttyUSB0").target == "/dev/ttyUSB0"
    assert SourceUrl.parse("serial://COM3").target == "COM3"
    assert SourceUrl.parse("sim:coning").target == "coning"


def test_sim_is_registered_by_the_simulator_and_drivers_import_no_driver():
    """In a fresh interpreter: drivers alone know no sim and load no driver; the simulator adds sim."""
    code = (
        "import sys\n"
        "import imutrack.drivers as d\n"
        "from imutrack.errors import SourceUrlError\n"
        "heavy = [m for m in ('numpy', 'serial', 'websockets', 'imutrack.drivers.serial_source',\n"
        "         'imutrack.drivers.replay', 'imutrack.drivers.phone', 'imutrack.simulator') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "assert 'sim' not in d.known_schemes()\n"
        "try:\n"
        "    d.open_source('sim')\n"
        "except SourceUrlError as e:\n"
        "    assert 'unknown source kind' in str(e)\n"
        "else:\n"
        "    raise AssertionError('sim opened without the simulator')\n"
        "assert 'imutrack.drivers.serial_source' not in sys.modules\n"
        "import imutrack.simulator\n"
        "print(type(d.open_source('sim:coning?rate=50')).__name__, 'sim' in d.known_schemes())\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd="/")
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["SimSource", "True"]


def test_sim_urls():
    sim = open_source("sim:coning?rate=100&seed=4&speed=2")
    assert isinstance(sim, SimSource)
    assert (sim.rate_hz, sim.seed, sim.speed, sim.profile_name) == (100.0, 4, 2.0, "coning")
    assert open_source("sim").profile_name == "random"
    assert url_problem("sim?rate=fast") == "rate must be a number > 0 and <= 10000, got 'fast'"
    assert url_problem("sim?rate=-5") == "rate must be a number > 0 and <= 10000, got '-5'"
    assert url_problem("sim?rate=10001") == "rate must be a number > 0 and <= 10000, got '10001'"
    assert url_problem("sim?seed=-1") == "seed must be an integer >= 0, got '-1'"
    assert url_problem("sim?seed=1.5") == "seed must be an integer >= 0, got '1.5'"
    assert url_problem("sim:wobble").startswith("unknown motion profile 'wobble'; known: ")


def test_one_handler_per_scheme(monkeypatch):
    monkeypatch.setattr(registry, "_HANDLERS", dict(registry._HANDLERS))
    seen = []

    def handler(url):
        seen.append(url)
        return SimSource("static")

    register_scheme("Test", handler)
    register_scheme("test", handler)  # the same handler again: nothing changes
    assert isinstance(open_source("TEST:target?a=1"), SimSource)
    assert seen == [SourceUrl("TEST:target?a=1", "test", "target", (("a", "1"),))]
    with pytest.raises(ValueError, match="already has a handler"):
        register_scheme("test", lambda url: None)
    with pytest.raises(ValueError, match="already has a handler"):
        register_scheme("serial", handler)
