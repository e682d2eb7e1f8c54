"""Phone source URLs, opened through the one registry."""

import pytest

from imutrack.drivers import open_source
from imutrack.drivers.phone.phyphox import PhyphoxSource
from imutrack.drivers.phone.sensorlogger import SensorLoggerPushSource
from imutrack.drivers.phone.sensorserver import SensorServerSource
from support import url_problem


def test_sensorserver_urls():
    s = open_source("sensorserver://192.168.1.20")
    assert isinstance(s, SensorServerSource) and (s.host, s.port) == ("192.168.1.20", 8080)
    s = open_source("sensorserver://phone:9000?sensors=gyr,acc&max_age=0.05")
    assert s.port == 9000 and s.sensors == {"gyr", "acc"} and s._stream.merger.max_age == 0.05
    assert s.name == "sensorserver://phone:9000"
    s = open_source("sensorserver://[fe80::1]:9001/")
    assert (s.host, s.port) == ("fe80::1", 9001) and s.url.startswith("ws://[fe80::1]:9001/")


def test_phyphox_urls():
    s = open_source("phyphox://10.0.0.5")
    assert isinstance(s, PhyphoxSource) and s.port == 8080 and set(s.buffers) == {"gyr", "acc", "mag"}
    s = open_source("phyphox://10.0.0.5:80?gyro=wx,wy,wz,tw&acc=none&mag=none")
    assert s.port == 80 and s.buffers == {"gyr": ("wx", "wy", "wz", "tw")} and not s.start
    assert open_source("phyphox://10.0.0.5?start=true").start


def test_sensorlogger_urls():
    s = open_source("sensorlogger:")
    assert isinstance(s, SensorLoggerPushSource) and s.platform == "android" and not s.standardised
    s = open_source("sensorlogger:?platform=iOS&standardised=ON&max_age=0.2")
    assert s.platform == "ios" and s.standardised and s.max_age == 0.2


@pytest.mark.parametrize("url, message", [
    ("sensorserver://", "no address"),
    ("sensorserver://phone:99999", "port must be an integer in 1..65535"),
    ("sensorserver://phone:x", "port must be an integer in 1..65535"),
    ("sensorserver://phone:0", "port must be an integer in 1..65535"),
    ("sensorserver://phone:8080/sensors", "the target is HOST"),
    ("sensorserver://phone?sensors=acc",
     "sensors must be comma-separated sensor kinds from gyr, acc, mag including gyr"),
    ("sensorserver://phone?sensors=gyr,,acc", "sensors must be"),
    ("sensorserver://phone?rate=5", "unknown option 'rate' (valid: sensors, max_age)"),
    ("sensorserver://phone?max_age=0", "max_age must be a number > 0"),
    ("sensorserver://phone?max_age=nan", "max_age must be a number > 0"),
    ("phyphox://phone:notaport", "port must be an integer in 1..65535"),
    ("phyphox://phone?gyro=a,b", "gyro must be 4 comma-separated buffer names"),
    ("phyphox://phone?gyro=none", "gyro must be 4"),
    ("phyphox://phone?acc=a,b%26c,d,e", "acc must be 4"),
    ("phyphox://phone?max_age=1&max_age=2", "option 'max_age' given twice"),
    ("phyphox://phone?start=maybe", "start must be true or false"),
    ("sensorlogger://phone", "takes no address"),
    ("sensorlogger:?platform=windows", "platform must be one of android, ios, got 'windows'"),
    ("sensorlogger:?standardised=maybe", "standardised must be true or false"),
    ("sensorlogger:?port=80", "unknown option 'port' (valid: platform, standardised, max_age)"),
])
def test_bad_urls_say_what_is_wrong(url, message):
    assert message in url_problem(url)
