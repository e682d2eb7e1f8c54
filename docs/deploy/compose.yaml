# mosquitto and two imutrack instances sharing the fleet lab/+/imu (README: Fleets over MQTT):
#
#   IMUTRACK_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))') \
#       docker compose -f docs/deploy/compose.yaml up --build
#
# Devices publish to the broker on port 1883 (lab/DEVICE/imu); estimates come back on
# imutrack/DEVICE/orientation; instance 0 answers on http://HOST:8000, instance 1 on :8001
# (both with the token: Authorization: Bearer TOKEN, or ?token=TOKEN). More instances: copy
# imutrack-1, give it partition=K/N and client_id imutrack-K, and the same N to every one.
services:
  mosquitto:
    image: eclipse-mosquitto:2
    ports: ["1883:1883"]
    volumes: ["./mosquitto.conf:/mosquitto/config/mosquitto.conf:ro"]
    restart: unless-stopped

  imutrack-0:
    build: {context: ../.., dockerfile: docs/deploy/Dockerfile}
    command: ["serve", "--host", "0.0.0.0",
              "--source", "mqtt://mosquitto:1883/lab/+/imu?partition=0/2&client_id=imutrack-0",
              "--publish", "mqtt://mosquitto:1883/imutrack"]
    environment: ["IMUTRACK_TOKEN"]
    ports: ["8000:8000"]
    depends_on: [mosquitto]
    restart: unless-stopped

  imutrack-1:
    build: {context: ../.., dockerfile: docs/deploy/Dockerfile}
    command: ["serve", "--host", "0.0.0.0",
              "--source", "mqtt://mosquitto:1883/lab/+/imu?partition=1/2&client_id=imutrack-1",
              "--publish", "mqtt://mosquitto:1883/imutrack"]
    environment: ["IMUTRACK_TOKEN"]
    ports: ["8001:8000"]
    depends_on: [mosquitto]
    restart: unless-stopped
