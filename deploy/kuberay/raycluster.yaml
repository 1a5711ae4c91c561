# A qg-dist Ray cluster on Kubernetes (KubeRay operator >= 1.1, Ray 2.61).
# Token auth: create the Secret first, from a token made with `ray get-auth-token --generate`:
#   kubectl create secret generic qg-dist-ray-token --from-literal=auth_token="$(ray get-auth-token)"
# Object storage: the tile store is QG_STORE (s3://...), credentials from the Secret qg-dist-s3
#   (keys AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY; AWS_ENDPOINT_URL for MinIO/GCS interop).
# Submit from outside: kubectl port-forward svc/qg-dist-head-svc 8265, then
#   RAY_AUTH_MODE=token qg submit --address http://127.0.0.1:8265 --wait -- batch ...
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: qg-dist
  labels: {app: qg-dist}
spec:
  rayVersion: "2.61.0"
  enableInTreeAutoscaling: true
  headGroupSpec:
    rayStartParams:
      dashboard-host: "0.0.0.0"
      num-cpus: "0"  # the head schedules, tile actors live on workers
    template:
      spec:
        containers:
          - name: ray-head
            image: ghcr.io/qg-dist/qg-dist:0.1.0
            ports:
              - {containerPort: 6379, name: gcs-server}
              - {containerPort: 8265, name: dashboard}
              - {containerPort: 10001, name: client}
            env:
              - {name: RAY_AUTH_MODE, value: token}
              - name: RAY_AUTH_TOKEN
                valueFrom: {secretKeyRef: {name: qg-dist-ray-token, key: auth_token}}
              - {name: QG_STORE, value: "s3://qg-dist/stores/city.zarr"}
            envFrom:
              - secretRef: {name: qg-dist-s3, optional: true}
            resources:
              requests: {cpu: "2", memory: 8Gi}
              limits: {cpu: "2", memory: 8Gi}
            volumeMounts:
              - {name: dshm, mountPath: /dev/shm}
        volumes:
          - name: dshm  # Ray's object store lives in /dev/shm: give it memory, not the 64 MiB default
            emptyDir: {medium: Memory, sizeLimit: 4Gi}
  workerGroupSpecs:
    - groupName: cpu
      replicas: 2
      minReplicas: 1
      maxReplicas: 16
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-worker
              image: ghcr.io/qg-dist/qg-dist:0.1.0
              env:
                - {name: RAY_AUTH_MODE, value: token}
                - name: RAY_AUTH_TOKEN
                  valueFrom: {secretKeyRef: {name: qg-dist-ray-token, key: auth_token}}
                - {name: QG_STORE, value: "s3://qg-dist/stores/city.zarr"}
              envFrom:
                - secretRef: {name: qg-dist-s3, optional: true}
              resources:  # 8 tile actors of 1 CPU / ~1.5 GB (ActorBudget, 10^6 Gaussians per tile)
                requests: {cpu: "8", memory: 32Gi}
                limits: {cpu: "8", memory: 32Gi}
              volumeMounts:
                - {name: dshm, mountPath: /dev/shm}
          volumes:
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 10Gi}
    - groupName: gpu
      replicas: 0
      minReplicas: 0
      maxReplicas: 4
      rayStartParams: {}
      template:
        spec:
          tolerations:
            - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
          containers:
            - name: ray-worker
              image: ghcr.io/qg-dist/qg-dist:0.1.0
              env:
                - {name: RAY_AUTH_MODE, value: token}
                - name: RAY_AUTH_TOKEN
                  valueFrom: {secretKeyRef: {name: qg-dist-ray-token, key: auth_token}}
                - {name: QG_STORE, value: "s3://qg-dist/stores/city.zarr"}
              envFrom:
                - secretRef: {name: qg-dist-s3, optional: true}
              resources:  # tile actors declare num_gpus 0.25 here: 4 per GPU
                requests: {cpu: "8", memory: 48Gi, nvidia.com/gpu: "1"}
                limits: {cpu: "8", memory: 48Gi, nvidia.com/gpu: "1"}
              volumeMounts:
                - {name: dshm, mountPath: /dev/shm}
          volumes:
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 16Gi}
