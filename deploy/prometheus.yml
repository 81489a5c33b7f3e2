# Prometheus for a phased-amp run, on the machine (or Ray head) that runs `phased-amp train`:
#   phased-amp train ... --metrics-port 9400
#   prometheus --config.file=deploy/prometheus.yml
# The learner serves its metrics and each rollout actor's (label `actor`) on --metrics-port, the balancer
# service on --metrics-port + 1 (both on 127.0.0.1; the addresses are in <run>/endpoints.json). Ray's own
# metrics come from the service-discovery file the Ray head writes (a head started with its dashboard,
# as `ray up` and KubeRay do). Alerts: deploy/alerts.yml; dashboard: deploy/grafana-dashboard.json.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - alerts.yml

scrape_configs:
  - job_name: phased-amp-learner
    static_configs:
      - targets: ["127.0.0.1:9400"]
  - job_name: phased-amp-balancer
    static_configs:
      - targets: ["127.0.0.1:9401"]
  # Every Ray node's metrics agent (and the autoscaler's and dashboard's metrics), kept up to date by Ray.
  # Ray's token authentication covers these endpoints: the token file is the one the cluster was started
  # with (RAY_AUTH_TOKEN_PATH, else ~/.ray/auth_token of the user that ran `ray start`; ubuntu on `ray up`).
  - job_name: ray
    file_sd_configs:
      - files: ["/tmp/ray/prom_metrics_service_discovery.json"]
    authorization:
      type: Bearer
      credentials_file: /home/ubuntu/.ray/auth_token
