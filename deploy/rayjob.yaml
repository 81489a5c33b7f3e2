# phased-amp on Kubernetes with KubeRay (operator >= 1.1): a Ray cluster of the deploy/Dockerfile image, the
# training run submitted to it, the cluster deleted when the run ends.
#   docker build -f deploy/Dockerfile -t <registry>/phased-amp:0.1.0 . && docker push <registry>/phased-amp:0.1.0
#   (set the image below), then:  kubectl apply -f deploy/rayjob.yaml
#   kubectl get rayjob phased-amp-walk;  kubectl logs -f job/phased-amp-walk   (the driver's output)
# The learner runs on the head (the job's driver); actors go to the worker pods (one CPU each).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: phased-amp-walk
  annotations:
    # KubeRay copies the RayJob's annotations to its RayCluster: the containers' own command runs, with
    # KubeRay's `ray start` command in $KUBERAY_GEN_RAY_START_CMD, so that the head's Ray system config
    # comes from `phased-amp ray-config`.
    ray.io/overwrite-container-cmd: "true"
spec:
  entrypoint: >-
    phased-amp train --address auto --motion walk --schedule phased --iterations 2400
    --actors 8 --envs-per-actor 64 --metrics-port 9400 --out /runs/walk
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 3600
  activeDeadlineSeconds: 86400
  rayClusterSpec:
    rayVersion: "2.61.0"  # constraints.txt's ray pin, the Ray inside the image
    headGroupSpec:
      rayStartParams:
        num-cpus: "1"  # the balancer (no CPU) and spare room; the learner is the job's driver process
        dashboard-host: "0.0.0.0"  # job submission goes through the dashboard
        metrics-export-port: "8080"
      template:
        spec:
          containers:
            - name: ray-head
              image: phased-amp:0.1.0
              command: ["/bin/bash", "-c", "--"]
              args: ['ulimit -n 65536; $KUBERAY_GEN_RAY_START_CMD --system-config="$(phased-amp ray-config)"']
              ports:
                - {containerPort: 6379, name: gcs-server}
                - {containerPort: 8265, name: dashboard}
                - {containerPort: 10001, name: client}
                - {containerPort: 8080, name: metrics}
              resources:
                requests: {cpu: "4", memory: 8Gi}
                limits: {cpu: "4", memory: 8Gi}
              volumeMounts:
                - {name: runs, mountPath: /runs}
          volumes:
            - name: runs
              emptyDir: {}  # a PersistentVolumeClaim keeps the run folder (checkpoints) after the job
    workerGroupSpecs:
      - groupName: cpu-actors  # 4 actors per pod: raise replicas with --actors
        replicas: 2
        minReplicas: 2
        maxReplicas: 2
        rayStartParams:
          metrics-export-port: "8080"
        template:
          spec:
            containers:
              - name: ray-worker
                image: phased-amp:0.1.0
                command: ["/bin/bash", "-c", "--"]
                args: ["ulimit -n 65536; $KUBERAY_GEN_RAY_START_CMD"]
                ports:
                  - {containerPort: 8080, name: metrics}
                resources:
                  requests: {cpu: "4", memory: 8Gi}
                  limits: {cpu: "4", memory: 8Gi}
