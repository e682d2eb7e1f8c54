"""Phone source URLs."""

import pytest

from imutrack.drivers.phone.phyphox import PhyphoxSource
from imutrack.drivers.phone.sensorlogger import SensorLoggerPushSource
from imutrack.drivers.phone.sensorserver import SensorServerSource
from imutrack.drivers.phone.url import open_phone_source


def test_sensorserver_urls():
    s = open_phone_source("sensorserver://192.168.1.20")
    assert isinstance(s, SensorServerSource) and (s.host, s.port) == ("192.168.1.20", 8080)
    s = open_phone_source("sensorserver://phone:9000?sensors=gyr,acc&max_age=0.05")
    assert s.port == 9000 and s.sensors == {"gyr", "acc"} and s._stream.merger.max_age == 0.05
    assert s.name == "sensorserver://phone:9000"


def test_phyphox_urls():
    s = open_phone_source("phyphox://10.0.0.5")
    assert isinstance(s, PhyphoxSource) and s.port == 8080 and set(s.buffers) == {"gyr", "acc", "mag"}
    s = open_phone_source("phyphox://10.0.0.5:80?gyro=wx,wy,wz,tw&acc=none&mag=none")
    assert s.port == 80 and s.buffers == {"gyr": ("wx", "wy", "wz", "tw")}


def test_sensorlogger_urls():
    s = open_phone_source("sensorlogger:")
    assert isinstance(s, SensorLoggerPushSource) and s.platform == "android" and not s.standardised
    s = open_phone_source("sensorlogger:?platform=ios&standardised=true&max_age=0.2")
    assert s.platform == "ios" and s.standardised and s.max_age == 0.2


@pytest.mark.parametrize("url", [
    "sensorserver://", "sensorserver://phone:99999", "sensorserver://phone:x", "sensorserver://phone?sensors=acc",
    "sensorserver://phone?rate=5", "sensorserver://phone?max_age=0", "sensorserver://phone?max_age=nan",
    "phyphox://phone?gyro=a,b", "phyphox://phone?gyro=none", "phyphox://phone?max_age=1&max_age=2",
    "sensorlogger://phone", "sensorlogger:?platform=windows", "sensorlogger:?standardised=maybe",
    "sensorlogger:?port=80", "serial:///dev/ttyUSB0",
])
def test_bad_urls_say_what_is_wrong(url):
    with pytest.raises(ValueError, match="'" + url.replace("?", r"\?"). replace("[", r"\[")):
        open_phone_source(url)
