# On-prem Ray cluster for phased-amp (machines you already have, reached over SSH):
#   ray up deploy/cluster-local.yaml
#   ray job submit --address http://127.0.0.1:8265 -- phased-amp train --address auto --actors 16 ...
# (after `ray dashboard deploy/cluster-local.yaml` forwards the head's dashboard port), then
#   ray down deploy/cluster-local.yaml
# Put your head's and workers' addresses below; every machine needs Python >= 3.10 and SSH access as
# ssh_user with the key. The cloud version of this file is deploy/cluster.yaml.
cluster_name: phased-amp-local

provider:
  type: local
  head_ip: 192.168.0.10
  worker_ips: [192.168.0.11, 192.168.0.12]

auth:
  ssh_user: ubuntu
  ssh_private_key: ~/.ssh/id_rsa

# All listed workers join and stay (an on-prem cluster is not scaled).
min_workers: 2
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 5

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
