# Ray cluster launcher (AWS) for qg-dist:  ray up deploy/cluster.yaml ; ray down deploy/cluster.yaml
# Token auth: generate the token locally first (`ray get-auth-token --generate` writes ~/.ray/auth_token);
# file_mounts copies it to every node and RAY_AUTH_MODE=token is set in every container.
# Submit:  ray attach/port-forward 8265, then  RAY_AUTH_MODE=token qg submit --address http://127.0.0.1:8265 -- ...
cluster_name: qg-dist
max_workers: 20
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

docker:
  image: ghcr.io/qg-dist/qg-dist:0.1.0
  container_name: qg-dist
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536
    - --shm-size=16g  # Ray's object store lives in /dev/shm
    - --env RAY_AUTH_MODE=token
    - --env RAY_AUTH_TOKEN_PATH=/home/ray/.ray/auth_token
    - --env QG_STORE=s3://qg-dist/stores/city.zarr
    - --volume /home/ubuntu/.ray:/home/ray/.ray:ro

file_mounts:
  /home/ubuntu/.ray/auth_token: ~/.ray/auth_token

available_node_types:
  head:
    resources: {CPU: 0}  # the head schedules; tile actors live on workers
    node_config:
      InstanceType: m6i.2xlarge
      IamInstanceProfile: {Name: qg-dist-s3-read}
  cpu_worker:
    min_workers: 1
    max_workers: 16
    resources: {}
    node_config:
      InstanceType: m6i.4xlarge
      IamInstanceProfile: {Name: qg-dist-s3-read}
  gpu_worker:
    min_workers: 0
    max_workers: 4
    resources: {GPU: 1}
    node_config:
      InstanceType: g5.2xlarge
      IamInstanceProfile: {Name: qg-dist-s3-read}

head_node_type: head

head_start_ray_commands:
  - ray stop
  - RAY_AUTH_MODE=token ray start --head --port=6379 --dashboard-host=0.0.0.0 --object-manager-port=8076 --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ray stop
  - RAY_AUTH_MODE=token ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
