# imutrack with its MQTT extra, from this checkout: docker build -f docs/deploy/Dockerfile .
FROM python:3.12-slim
COPY . /src
RUN pip install --no-cache-dir '/src[mqtt]' && rm -rf /src
ENV IMUTRACK_CACHE_DIR=/tmp/imutrack-cache
ENTRYPOINT ["imutrack"]
