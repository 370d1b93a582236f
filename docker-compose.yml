# Written by `.venv/bin/python deploy/compose.py --num-evs 30`: edit that script, not this file.
# TLS and SuperNode authentication on
# docker compose up   (run-config key K overridden by FEDV2G_K in capitals, e.g.
#                      FEDV2G_NUM_SERVER_ROUNDS=5 FEDV2G_EPISODES_PER_ROUND=4 docker compose up)
services:
  credentials:
    build:
      context: .
      dockerfile: deploy/Dockerfile
    image: fedv2g:local
    command:
      - python
      - /app/deploy/credentials.py
      - --num-evs
      - '30'
      - --ca-dir
      - /var/lib/fedv2g/ca
      - --ca-key-dir
      - /var/lib/fedv2g/ca-key
      - --grid-dir
      - /var/lib/fedv2g/grid
      - --superlink-dir
      - /var/lib/fedv2g/superlink
      - --keys-dir
      - /var/lib/fedv2g/keys
      - --evs-dir
      - /var/lib/fedv2g/evs
    volumes:
      - grid-secret:/var/lib/fedv2g/grid
      - ev-0:/var/lib/fedv2g/evs/ev-0
      - ev-1:/var/lib/fedv2g/evs/ev-1
      - ev-2:/var/lib/fedv2g/evs/ev-2
      - ev-3:/var/lib/fedv2g/evs/ev-3
      - ev-4:/var/lib/fedv2g/evs/ev-4
      - ev-5:/var/lib/fedv2g/evs/ev-5
      - ev-6:/var/lib/fedv2g/evs/ev-6
      - ev-7:/var/lib/fedv2g/evs/ev-7
      - ev-8:/var/lib/fedv2g/evs/ev-8
      - ev-9:/var/lib/fedv2g/evs/ev-9
      - ev-10:/var/lib/fedv2g/evs/ev-10
      - ev-11:/var/lib/fedv2g/evs/ev-11
      - ev-12:/var/lib/fedv2g/evs/ev-12
      - ev-13:/var/lib/fedv2g/evs/ev-13
      - ev-14:/var/lib/fedv2g/evs/ev-14
      - ev-15:/var/lib/fedv2g/evs/ev-15
      - ev-16:/var/lib/fedv2g/evs/ev-16
      - ev-17:/var/lib/fedv2g/evs/ev-17
      - ev-18:/var/lib/fedv2g/evs/ev-18
      - ev-19:/var/lib/fedv2g/evs/ev-19
      - ev-20:/var/lib/fedv2g/evs/ev-20
      - ev-21:/var/lib/fedv2g/evs/ev-21
      - ev-22:/var/lib/fedv2g/evs/ev-22
      - ev-23:/var/lib/fedv2g/evs/ev-23
      - ev-24:/var/lib/fedv2g/evs/ev-24
      - ev-25:/var/lib/fedv2g/evs/ev-25
      - ev-26:/var/lib/fedv2g/evs/ev-26
      - ev-27:/var/lib/fedv2g/evs/ev-27
      - ev-28:/var/lib/fedv2g/evs/ev-28
      - ev-29:/var/lib/fedv2g/evs/ev-29
      - ca:/var/lib/fedv2g/ca
      - ca-key:/var/lib/fedv2g/ca-key
      - superlink-tls:/var/lib/fedv2g/superlink
      - node-keys:/var/lib/fedv2g/keys
  grid:
    image: fedv2g:local
    pull_policy: never
    command:
      - fedv2g
      - grid
      - serve
      - --host
      - 0.0.0.0
      - --port
      - '50151'
      - --solver
      - ${FEDV2G_SOLVER:-sweep}
      - --secret-file
      - /var/lib/fedv2g/grid/grid.secret
      - --tls-cert
      - /var/lib/fedv2g/grid/grid.pem
      - --tls-key
      - /var/lib/fedv2g/grid/grid.key
      - --run-config
      - algo="${FEDV2G_ALGO:-fedsac}" seed=${FEDV2G_SEED:-0} num-server-rounds=${FEDV2G_NUM_SERVER_ROUNDS:-3} episodes-per-round=${FEDV2G_EPISODES_PER_ROUND:-4} world="${FEDV2G_WORLD:-paper}" fleet-seed=${FEDV2G_FLEET_SEED:-0} observe-grid=${FEDV2G_OBSERVE_GRID:-false} price-source="${FEDV2G_PRICE_SOURCE:-auto}" gradient-steps=${FEDV2G_GRADIENT_STEPS:-12} learning-starts=${FEDV2G_LEARNING_STARTS:-128} warmup-policy="${FEDV2G_WARMUP_POLICY:-uniform}" batch-size=${FEDV2G_BATCH_SIZE:-128} init-alpha=${FEDV2G_INIT_ALPHA:-0.02} gamma=${FEDV2G_GAMMA:-0.9} idle-band=${FEDV2G_IDLE_BAND:-0.05} deadline-guard=${FEDV2G_DEADLINE_GUARD:-false} critic-layer-norm=${FEDV2G_CRITIC_LAYER_NORM:-false} actor-lr=${FEDV2G_ACTOR_LR:-0.0001} critic-lr=${FEDV2G_CRITIC_LR:-0.0003} tau=${FEDV2G_TAU:-0.005} reward-scale=${FEDV2G_REWARD_SCALE:-1.0} n-step=${FEDV2G_N_STEP:-1} day-end="${FEDV2G_DAY_END:-auto}" sync-targets=${FEDV2G_SYNC_TARGETS:-false} action-levels="${FEDV2G_ACTION_LEVELS:--0.2 0 0.5 1}" target-entropy-scale=${FEDV2G_TARGET_ENTROPY_SCALE:-0.3} ev-phase=${FEDV2G_EV_PHASE:-false} test-action="${FEDV2G_TEST_ACTION:-mean}" episode-batching=${FEDV2G_EPISODE_BATCHING:-false} episode-wire="${FEDV2G_EPISODE_WIRE:-batch}" strategy="${FEDV2G_STRATEGY:-fedavg}" trim-beta=${FEDV2G_TRIM_BETA:-0.2} byzantine-nodes=${FEDV2G_BYZANTINE_NODES:-0} dp-clipping-norm=${FEDV2G_DP_CLIPPING_NORM:-0.0} dp-noise-multiplier=${FEDV2G_DP_NOISE_MULTIPLIER:-0.0} slot-deadline-s=${FEDV2G_SLOT_DEADLINE_S:-5.0} first-slot-deadline-s=${FEDV2G_FIRST_SLOT_DEADLINE_S:-180.0} round-timeout-s=${FEDV2G_ROUND_TIMEOUT_S:-3600.0} nodes-timeout-s=${FEDV2G_NODES_TIMEOUT_S:-600.0} max-empty-rounds=${FEDV2G_MAX_EMPTY_ROUNDS:-2} resume=${FEDV2G_RESUME:-false} eval-days=${FEDV2G_EVAL_DAYS:-100} device="${FEDV2G_DEVICE:-cpu}" torch-threads=${FEDV2G_TORCH_THREADS:-0} num-evs=30 grid-address="grid:50151" grid-spawn=false grid-secret-file="" out-dir="/var/lib/fedv2g/out" state-dir="/var/lib/fedv2g/ev/state" price-dir="/var/lib/fedv2g/prices"
      - --restart-marker
      - /var/lib/fedv2g/grid-started
    restart: on-failure
    volumes:
      - grid-secret:/var/lib/fedv2g/grid:ro
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
    expose:
      - '50151'
    depends_on:
      credentials:
        condition: service_completed_successfully
  superlink:
    image: fedv2g:local
    pull_policy: never
    command:
      - flower-superlink
      - --ssl-certfile
      - /var/lib/fedv2g/superlink/superlink.pem
      - --ssl-keyfile
      - /var/lib/fedv2g/superlink/superlink.key
      - --ssl-ca-certfile
      - /var/lib/fedv2g/ca/ca.pem
      - --enable-supernode-auth
      - --disable-runtime-dependency-installation
      - --isolation
      - process
      - --host
      - 0.0.0.0
      - --port
      - '9091'
    environment:
      FLWR_HOME: /var/lib/fedv2g/flwr
    volumes:
      - superlink-tls:/var/lib/fedv2g/superlink:ro
      - ca:/var/lib/fedv2g/ca:ro
    expose:
      - '9091'
    depends_on:
      credentials:
        condition: service_completed_successfully
  register:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-register.sh
      - /var/lib/fedv2g/keys
      - '30'
    environment:
      FEDV2G_SUPERLINK: superlink:9091
      FEDV2G_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
    volumes:
      - node-keys:/var/lib/fedv2g/keys:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      superlink:
        condition: service_started
  serverapp:
    image: fedv2g:local
    pull_policy: never
    command:
      - flower-superexec
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --runtime-api-address
      - superlink:9091
    environment:
      FLWR_HOME: /var/lib/fedv2g/flwr
    volumes:
      - ${FEDV2G_OUT:-./runs/compose}:/var/lib/fedv2g/out
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      superlink:
        condition: service_started
      supernode-0:
        condition: service_started
      supernode-1:
        condition: service_started
      supernode-2:
        condition: service_started
      supernode-3:
        condition: service_started
      supernode-4:
        condition: service_started
      supernode-5:
        condition: service_started
      supernode-6:
        condition: service_started
      supernode-7:
        condition: service_started
      supernode-8:
        condition: service_started
      supernode-9:
        condition: service_started
      supernode-10:
        condition: service_started
      supernode-11:
        condition: service_started
      supernode-12:
        condition: service_started
      supernode-13:
        condition: service_started
      supernode-14:
        condition: service_started
      supernode-15:
        condition: service_started
      supernode-16:
        condition: service_started
      supernode-17:
        condition: service_started
      supernode-18:
        condition: service_started
      supernode-19:
        condition: service_started
      supernode-20:
        condition: service_started
      supernode-21:
        condition: service_started
      supernode-22:
        condition: service_started
      supernode-23:
        condition: service_started
      supernode-24:
        condition: service_started
      supernode-25:
        condition: service_started
      supernode-26:
        condition: service_started
      supernode-27:
        condition: service_started
      supernode-28:
        condition: service_started
      supernode-29:
        condition: service_started
  supernode-0:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '0'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-0:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-1:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '1'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-1:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-2:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '2'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-2:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-3:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '3'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-3:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-4:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '4'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-4:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-5:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '5'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-5:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-6:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '6'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-6:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-7:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '7'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-7:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-8:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '8'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-8:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-9:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '9'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-9:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-10:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '10'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-10:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-11:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '11'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-11:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-12:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '12'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-12:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-13:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '13'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-13:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-14:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '14'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-14:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-15:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '15'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-15:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-16:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '16'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-16:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-17:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '17'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-17:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-18:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '18'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-18:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-19:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '19'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-19:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-20:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '20'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-20:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-21:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '21'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-21:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-22:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '22'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-22:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-23:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '23'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-23:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-24:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '24'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-24:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-25:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '25'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-25:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-26:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '26'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-26:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-27:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '27'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-27:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-28:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '28'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-28:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  supernode-29:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-supernode.sh
      - flower-supernode
      - --root-certificates
      - /var/lib/fedv2g/ca/ca.pem
      - --auth-supernode-private-key
      - /var/lib/fedv2g/ev/node.key
      - --superlink
      - superlink:9091
      - --port
      - '9094'
    environment:
      FEDV2G_PARTITION_ID: '29'
      FEDV2G_NUM_PARTITIONS: '30'
      FEDV2G_GRID_ADDRESS: grid:50151
      FEDV2G_GRID_TOKEN_FILE: /var/lib/fedv2g/ev/grid-token
      FEDV2G_GRID_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
      GRPC_EXPERIMENTS: -event_engine_client
    volumes:
      - ev-29:/var/lib/fedv2g/ev
      - ${FEDV2G_PRICE_DIR:-./common/ev_world/data/isone}:/var/lib/fedv2g/prices:ro
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      grid:
        condition: service_started
      register:
        condition: service_completed_successfully
    restart: on-failure
  run:
    image: fedv2g:local
    pull_policy: never
    command:
      - bash
      - /app/deploy/entrypoint-run.sh
      - flwr
      - run
      - /app
      - fedv2g
      - --run-config
      - algo="${FEDV2G_ALGO:-fedsac}" seed=${FEDV2G_SEED:-0} num-server-rounds=${FEDV2G_NUM_SERVER_ROUNDS:-3} episodes-per-round=${FEDV2G_EPISODES_PER_ROUND:-4} world="${FEDV2G_WORLD:-paper}" fleet-seed=${FEDV2G_FLEET_SEED:-0} observe-grid=${FEDV2G_OBSERVE_GRID:-false} price-source="${FEDV2G_PRICE_SOURCE:-auto}" gradient-steps=${FEDV2G_GRADIENT_STEPS:-12} learning-starts=${FEDV2G_LEARNING_STARTS:-128} warmup-policy="${FEDV2G_WARMUP_POLICY:-uniform}" batch-size=${FEDV2G_BATCH_SIZE:-128} init-alpha=${FEDV2G_INIT_ALPHA:-0.02} gamma=${FEDV2G_GAMMA:-0.9} idle-band=${FEDV2G_IDLE_BAND:-0.05} deadline-guard=${FEDV2G_DEADLINE_GUARD:-false} critic-layer-norm=${FEDV2G_CRITIC_LAYER_NORM:-false} actor-lr=${FEDV2G_ACTOR_LR:-0.0001} critic-lr=${FEDV2G_CRITIC_LR:-0.0003} tau=${FEDV2G_TAU:-0.005} reward-scale=${FEDV2G_REWARD_SCALE:-1.0} n-step=${FEDV2G_N_STEP:-1} day-end="${FEDV2G_DAY_END:-auto}" sync-targets=${FEDV2G_SYNC_TARGETS:-false} action-levels="${FEDV2G_ACTION_LEVELS:--0.2 0 0.5 1}" target-entropy-scale=${FEDV2G_TARGET_ENTROPY_SCALE:-0.3} ev-phase=${FEDV2G_EV_PHASE:-false} test-action="${FEDV2G_TEST_ACTION:-mean}" episode-batching=${FEDV2G_EPISODE_BATCHING:-false} episode-wire="${FEDV2G_EPISODE_WIRE:-batch}" strategy="${FEDV2G_STRATEGY:-fedavg}" trim-beta=${FEDV2G_TRIM_BETA:-0.2} byzantine-nodes=${FEDV2G_BYZANTINE_NODES:-0} dp-clipping-norm=${FEDV2G_DP_CLIPPING_NORM:-0.0} dp-noise-multiplier=${FEDV2G_DP_NOISE_MULTIPLIER:-0.0} slot-deadline-s=${FEDV2G_SLOT_DEADLINE_S:-5.0} first-slot-deadline-s=${FEDV2G_FIRST_SLOT_DEADLINE_S:-180.0} round-timeout-s=${FEDV2G_ROUND_TIMEOUT_S:-3600.0} nodes-timeout-s=${FEDV2G_NODES_TIMEOUT_S:-600.0} max-empty-rounds=${FEDV2G_MAX_EMPTY_ROUNDS:-2} resume=${FEDV2G_RESUME:-false} eval-days=${FEDV2G_EVAL_DAYS:-100} device="${FEDV2G_DEVICE:-cpu}" torch-threads=${FEDV2G_TORCH_THREADS:-0} num-evs=30 grid-address="grid:50151" grid-spawn=false grid-secret-file="" out-dir="/var/lib/fedv2g/out" state-dir="/var/lib/fedv2g/ev/state" price-dir="/var/lib/fedv2g/prices"
      - --stream
    environment:
      FEDV2G_SUPERLINK: superlink:9091
      FEDV2G_ROOT_CERT: /var/lib/fedv2g/ca/ca.pem
      FLWR_HOME: /var/lib/fedv2g/flwr
    volumes:
      - ca:/var/lib/fedv2g/ca:ro
    depends_on:
      superlink:
        condition: service_started
volumes:
  grid-secret: {}
  ev-0: {}
  ev-1: {}
  ev-2: {}
  ev-3: {}
  ev-4: {}
  ev-5: {}
  ev-6: {}
  ev-7: {}
  ev-8: {}
  ev-9: {}
  ev-10: {}
  ev-11: {}
  ev-12: {}
  ev-13: {}
  ev-14: {}
  ev-15: {}
  ev-16: {}
  ev-17: {}
  ev-18: {}
  ev-19: {}
  ev-20: {}
  ev-21: {}
  ev-22: {}
  ev-23: {}
  ev-24: {}
  ev-25: {}
  ev-26: {}
  ev-27: {}
  ev-28: {}
  ev-29: {}
  ca: {}
  ca-key: {}
  superlink-tls: {}
  node-keys: {}
