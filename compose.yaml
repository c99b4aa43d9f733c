# EZREAL on the robot: the router, the four services and the camera, one container each, from ./Dockerfile.
#
#   ezreal certs generate --out ./certs --hosts <robot LAN IP>      # once; copy ./certs to the workstation
#   docker compose up -d                                            # robot, perception on the robot
#   docker compose up -d router base_driver camera memory planner   # robot, perception remote
#   docker compose --profile remote-perception up -d perception-remote   # on the GPU workstation
#
# Every container uses the host network (the router's TLS listener is the robot's LAN address; the
# base driver needs can0), and every session is mutual TLS with the certificate of its role; the
# router's access control (config/zenoh/router-remote.json5) decides what each may publish.
# docs/deployment.md has the topology, the certificates and the measured link figures.
# tests/test_deploy_compose.py checks every `command` and healthcheck below against the real CLI parser.
#
# Health: the router is healthy once its TLS port accepts connections; a service once
# `ezreal status --role <role>` finds it alive and answering its health query (exit code 0). Every
# service waits for a healthy router (depends_on: condition: service_healthy) instead of racing it
# into a restart loop.

name: ezreal

x-ezreal: &ezreal
  image: ezreal:latest
  build:
    context: .
    dockerfile: Dockerfile
  network_mode: host
  init: true
  restart: unless-stopped
  stop_signal: SIGTERM
  stop_grace_period: 10s
  environment:
    EZREAL_ROBOT: ${EZREAL_ROBOT:-scout}
    EZREAL_TLS_DIR: /certs
    EZREAL_LOG: ${EZREAL_LOG:-INFO}
  volumes:
    - ${EZREAL_CERTS:-./certs}:/certs:ro

services:
  router:
    <<: *ezreal
    command: ["ezreal", "router", "--profile", "router-remote"]
    healthcheck:
      # the TLS listener of config/zenoh/router-remote.json5 accepts connections
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7448), 2).close()"]
      interval: 5s
      timeout: 3s
      retries: 3
      start_period: 20s

  base_driver:
    <<: *ezreal
    # The real Scout-Mini over SocketCAN. can0 is a network interface of the host, reachable through
    # the host network (CAN_RAW sockets need no capability); NET_ADMIN lets the container set its bit
    # rate and bring it up (`ip link set can0 type can bitrate 500000 && ip link set can0 up`).
    # A USB serial adapter (slcan) would also need `devices: ["/dev/ttyACM0:/dev/ttyACM0"]`.
    command: ["ezreal", "run", "base_driver", "--profile", "robot-remote", "--driver", "scout",
              "--can-interface", "socketcan", "--can-channel", "can0", "--can-bitrate", "500000"]
    cap_add: [NET_ADMIN]
    depends_on:
      router: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "ezreal", "status", "--profile", "robot-remote", "--tls-identity", "tools", "--wait", "3",
             "--timeout", "2", "--role", "base_driver"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 60s

  camera:
    <<: *ezreal
    # The RealSense D4xx over USB (docs/camera.md). The pyrealsense2 wheel talks to the camera through
    # libusb, so the container needs the USB device nodes: /dev/bus/usb is bind-mounted (not listed
    # under `devices:`, which would freeze the node numbers at start: a re-plugged camera gets new
    # ones) and `device_cgroup_rules` lets it open any USB character device (major 189). The host
    # still needs librealsense's udev rules for a non-root user (docs/camera.md "Permissions").
    # An opencv source instead (a UVC webcam): `devices: ["/dev/video0:/dev/video0"]` and
    # `--source opencv --device /dev/video0`.
    command: ["ezreal", "run", "camera", "--profile", "robot-remote", "--source", "realsense"]
    volumes:
      - ${EZREAL_CERTS:-./certs}:/certs:ro
      - /dev/bus/usb:/dev/bus/usb
    device_cgroup_rules: ["c 189:* rmw"]
    depends_on:
      router: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "ezreal", "status", "--profile", "robot-remote", "--tls-identity", "tools", "--wait", "3",
             "--timeout", "2", "--role", "camera"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 30s

  perception:
    <<: *ezreal
    command: ["ezreal", "run", "perception", "--profile", "robot-remote"]
    depends_on:
      router: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "ezreal", "status", "--profile", "robot-remote", "--tls-identity", "tools", "--wait", "3",
             "--timeout", "2", "--role", "perception"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 120s  # the encoder's weights load first

  memory:
    <<: *ezreal
    command: ["ezreal", "run", "memory", "--profile", "robot-remote", "--state-dir", "/var/lib/ezreal/memory"]
    volumes:
      - ${EZREAL_CERTS:-./certs}:/certs:ro
      - memory-state:/var/lib/ezreal/memory
    depends_on:
      router: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "ezreal", "status", "--profile", "robot-remote", "--tls-identity", "tools", "--wait", "3",
             "--timeout", "2", "--role", "memory"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 60s

  planner:
    <<: *ezreal
    command: ["ezreal", "run", "planner", "--profile", "robot-remote"]
    depends_on:
      router: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "ezreal", "status", "--profile", "robot-remote", "--tls-identity", "tools", "--wait", "3",
             "--timeout", "2", "--role", "planner"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 60s

  # Perception on a GPU workstation: a zenoh client of the robot's router over mutual TLS, fed the
  # JPEG copy of the camera. Start it on the workstation, and leave `perception` off on the robot.
  perception-remote:
    <<: *ezreal
    profiles: ["remote-perception"]
    image: ezreal:gpu
    build:
      context: .
      dockerfile: Dockerfile
      args:
        TORCH_INDEX_URL: ${EZREAL_TORCH_INDEX_URL:-https://download.pytorch.org/whl/cu128}
    command: ["ezreal", "run", "perception", "--profile", "workstation",
              "--connect", "tls/${EZREAL_ROBOT_HOST:-ezreal-robot}:7448",
              "--encoder", "hf:openai/clip-vit-base-patch32"]
    healthcheck:
      # the same router as the service: the robot's, over the LAN
      test: ["CMD", "ezreal", "status", "--profile", "workstation", "--connect",
             "tls/${EZREAL_ROBOT_HOST:-ezreal-robot}:7448", "--tls-identity", "tools", "--wait", "3",
             "--timeout", "2", "--role", "perception"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 120s
    environment:
      EZREAL_ROBOT: ${EZREAL_ROBOT:-scout}
      EZREAL_TLS_DIR: /certs
      EZREAL_LOG: ${EZREAL_LOG:-INFO}
      # The workstation's remote-link settings (docs/deployment.md, "JPEG on the link").
      EZREAL_SET: ${EZREAL_REMOTE_PERCEPTION_SET:-perception.node.rgb_stream=camera/rgb_jpeg;perception.node.use_depth=false}
      HF_HUB_OFFLINE: "1"
    volumes:
      - ${EZREAL_CERTS:-./certs}:/certs:ro
      # CLIP weights, downloaded beforehand (nothing is fetched at run time).
      - ${EZREAL_HF_CACHE:-~/.cache/huggingface}:/root/.cache/huggingface:ro
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  # One-shot: `docker compose --profile setup run --rm certs --hosts <robot LAN IP>`
  certs:
    <<: *ezreal
    profiles: ["setup"]
    restart: "no"
    entrypoint: ["ezreal", "certs", "generate", "--out", "/certs"]
    command: ["--hosts", "${EZREAL_ROBOT_HOST:-ezreal-robot}"]
    volumes:
      - ${EZREAL_CERTS:-./certs}:/certs

volumes:
  memory-state:
