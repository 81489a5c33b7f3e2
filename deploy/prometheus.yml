# Prometheus scrape configuration for a phased-amp run.
#   prometheus --config.file=deploy/prometheus.yml
# The learner serves its training metrics on --metrics-port (default 9400) and the balancer service
# serves its own on --metrics-port + 1 (written to <run>/endpoints.json). On a cluster, replace
# 127.0.0.1 with the head node (learner) and the node that runs the balancer actor.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: phased-amp-learner
    static_configs:
      - targets: ["127.0.0.1:9400"]
  - job_name: phased-amp-balancer
    static_configs:
      - targets: ["127.0.0.1:9401"]
  # Ray's own metrics (needs ray[default]; `ray start --metrics-export-port=8080`).
  - job_name: ray
    static_configs:
      - targets: ["127.0.0.1:8080"]
