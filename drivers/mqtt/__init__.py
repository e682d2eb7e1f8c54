"""MQTT: devices on a broker as sources, and the one client per broker that they share.

``mqtt://`` and ``mqtts://`` URLs open through ``imutrack.drivers.open_source`` (``source.open_url``):
a topic is one device, a filter with wildcards a fleet of them. ``broker`` reads the address,
credentials and TLS files of a URL; ``bus`` is the client (paho-mqtt, the extra ``imutrack[mqtt]``,
imported only when a URL is opened); ``topics`` the filters, device names and partitions;
``payload`` what a message carries. Nothing here imports paho at import time.
"""
