# Ray cluster for phased-amp on a cloud:  ray up deploy/cluster.yaml
# Then:  ray dashboard deploy/cluster.yaml   (forwards the head's dashboard to 127.0.0.1:8265), and
#   ray job submit --address http://127.0.0.1:8265 -- phased-amp train --address auto --actors 16 \
#     --motion walk --schedule phased --metrics-port 9400 --out /home/ubuntu/runs/walk
# Finally:  ray down deploy/cluster.yaml
# Fill in your provider; the rest is the same on any cloud. CPU-only workers are enough for the actors.
# Machines you already have: deploy/cluster-local.yaml; Kubernetes: deploy/rayjob.yaml.
cluster_name: phased-amp
max_workers: 4
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws            # or gcp, azure, local (see the Ray cluster launcher docs)
  region: us-west-2

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    resources: {}
    node_config:
      InstanceType: c6i.4xlarge
  cpu_worker:
    min_workers: 0
    max_workers: 4
    resources: {}
    node_config:
      InstanceType: c6i.4xlarge

head_node_type: head

file_mounts:
  /home/ubuntu/phased-amp: .

setup_commands:
  - python3 -m venv ~/venv && ~/venv/bin/pip install -c ~/phased-amp/constraints.txt -e ~/phased-amp
  - grep -q 'source ~/venv/bin/activate' ~/.bashrc || echo 'source ~/venv/bin/activate' >> ~/.bashrc

head_start_ray_commands:
  - ray stop
  # The Ray settings training runs under (`phased-amp ray-config` prints actors.ray_setup.ray_system_config()).
  - ray start --head --port=6379 --metrics-export-port=8080 --autoscaling-config=~/ray_bootstrap_config.yaml --system-config="$(phased-amp ray-config)"

worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379 --metrics-export-port=8080
