# qg-dist Ray jobs on Kubernetes (KubeRay RayJob): each brings up its own cluster (the spec of
# deploy/kuberay/raycluster.yaml at a fixed size, plus the PVC qg-data at /data on the head, where the job
# driver runs), runs one jobs/ entrypoint, and shuts the cluster down. The tile store is on object storage
# (QG_STORE, s3://...). Token auth: the Secret qg-dist-ray-token (see raycluster.yaml); the submitter pod
# carries the token too.   kubectl apply -f deploy/kuberay/rayjob.yaml
# tests/test_deploy.py checks this file against raycluster.yaml and the code.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: qg-index-city
  labels:
    app: qg-dist
spec:
  entrypoint: python /home/ray/qg-dist/jobs/index_scene.py /data/scenes/city.ply --out $QG_STORE --max-per-tile 1000000
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  backoffLimit: 1
  activeDeadlineSeconds: 7200
  submitterPodTemplate:
    spec:
      restartPolicy: Never
      containers:
      - name: ray-job-submitter
        image: ghcr.io/qg-dist/qg-dist:0.1.0
        env:
        - name: RAY_AUTH_MODE
          value: token
        - name: RAY_AUTH_TOKEN
          valueFrom:
            secretKeyRef:
              name: qg-dist-ray-token
              key: auth_token
        resources:
          requests:
            cpu: 500m
            memory: 512Mi
          limits:
            cpu: '1'
            memory: 1Gi
  rayClusterSpec:
    rayVersion: 2.61.0
    enableInTreeAutoscaling: false
    headGroupSpec:
      rayStartParams:
        dashboard-host: 0.0.0.0
        num-cpus: '0'
      template:
        spec:
          containers:
          - name: ray-head
            image: ghcr.io/qg-dist/qg-dist:0.1.0
            ports:
            - containerPort: 6379
              name: gcs-server
            - containerPort: 8265
              name: dashboard
            - containerPort: 10001
              name: client
            env:
            - name: RAY_AUTH_MODE
              value: token
            - name: RAY_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: qg-dist-ray-token
                  key: auth_token
            - name: QG_STORE
              value: s3://qg-dist/stores/city.zarr
            envFrom:
            - secretRef:
                name: qg-dist-s3
                optional: true
            resources:
              requests:
                cpu: '2'
                memory: 8Gi
              limits:
                cpu: '2'
                memory: 8Gi
            volumeMounts:
            - name: dshm
              mountPath: /dev/shm
            - name: data
              mountPath: /data
          volumes:
          - name: dshm
            emptyDir:
              medium: Memory
              sizeLimit: 4Gi
          - name: data
            persistentVolumeClaim:
              claimName: qg-data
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
            - name: RAY_AUTH_MODE
              value: token
            - name: RAY_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: qg-dist-ray-token
                  key: auth_token
            - name: QG_STORE
              value: s3://qg-dist/stores/city.zarr
            envFrom:
            - secretRef:
                name: qg-dist-s3
                optional: true
            resources:
              requests:
                cpu: '8'
                memory: 32Gi
              limits:
                cpu: '8'
                memory: 32Gi
            volumeMounts:
            - name: dshm
              mountPath: /dev/shm
          volumes:
          - name: dshm
            emptyDir:
              medium: Memory
              sizeLimit: 10Gi
    - groupName: gpu
      replicas: 0
      minReplicas: 0
      maxReplicas: 4
      rayStartParams: {}
      template:
        spec:
          tolerations:
          - key: nvidia.com/gpu
            operator: Exists
            effect: NoSchedule
          containers:
          - name: ray-worker
            image: ghcr.io/qg-dist/qg-dist:0.1.0
            env:
            - name: RAY_AUTH_MODE
              value: token
            - name: RAY_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: qg-dist-ray-token
                  key: auth_token
            - name: QG_STORE
              value: s3://qg-dist/stores/city.zarr
            envFrom:
            - secretRef:
                name: qg-dist-s3
                optional: true
            resources:
              requests:
                cpu: '8'
                memory: 48Gi
                nvidia.com/gpu: '1'
              limits:
                cpu: '8'
                memory: 48Gi
                nvidia.com/gpu: '1'
            volumeMounts:
            - name: dshm
              mountPath: /dev/shm
          volumes:
          - name: dshm
            emptyDir:
              medium: Memory
              sizeLimit: 16Gi
---
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: qg-batch-city
  labels:
    app: qg-dist
spec:
  entrypoint: python /home/ray/qg-dist/jobs/batch_query.py /data/scenes/city.ply --queries /data/queries/city.txt --out /data/results/city
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  backoffLimit: 1
  activeDeadlineSeconds: 7200
  submitterPodTemplate:
    spec:
      restartPolicy: Never
      containers:
      - name: ray-job-submitter
        image: ghcr.io/qg-dist/qg-dist:0.1.0
        env:
        - name: RAY_AUTH_MODE
          value: token
        - name: RAY_AUTH_TOKEN
          valueFrom:
            secretKeyRef:
              name: qg-dist-ray-token
              key: auth_token
        resources:
          requests:
            cpu: 500m
            memory: 512Mi
          limits:
            cpu: '1'
            memory: 1Gi
  rayClusterSpec:
    rayVersion: 2.61.0
    enableInTreeAutoscaling: false
    headGroupSpec:
      rayStartParams:
        dashboard-host: 0.0.0.0
        num-cpus: '0'
      template:
        spec:
          containers:
          - name: ray-head
            image: ghcr.io/qg-dist/qg-dist:0.1.0
            ports:
            - containerPort: 6379
              name: gcs-server
            - containerPort: 8265
              name: dashboard
            - containerPort: 10001
              name: client
            env:
            - name: RAY_AUTH_MODE
              value: token
            - name: RAY_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: qg-dist-ray-token
                  key: auth_token
            - name: QG_STORE
              value: s3://qg-dist/stores/city.zarr
            envFrom:
            - secretRef:
                name: qg-dist-s3
                optional: true
            resources:
              requests:
                cpu: '2'
                memory: 8Gi
              limits:
                cpu: '2'
                memory: 8Gi
            volumeMounts:
            - name: dshm
              mountPath: /dev/shm
            - name: data
              mountPath: /data
          volumes:
          - name: dshm
            emptyDir:
              medium: Memory
              sizeLimit: 4Gi
          - name: data
            persistentVolumeClaim:
              claimName: qg-data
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
            - name: RAY_AUTH_MODE
              value: token
            - name: RAY_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: qg-dist-ray-token
                  key: auth_token
            - name: QG_STORE
              value: s3://qg-dist/stores/city.zarr
            envFrom:
            - secretRef:
                name: qg-dist-s3
                optional: true
            resources:
              requests:
                cpu: '8'
                memory: 32Gi
              limits:
                cpu: '8'
                memory: 32Gi
            volumeMounts:
            - name: dshm
              mountPath: /dev/shm
          volumes:
          - name: dshm
            emptyDir:
              medium: Memory
              sizeLimit: 10Gi
    - groupName: gpu
      replicas: 0
      minReplicas: 0
      maxReplicas: 4
      rayStartParams: {}
      template:
        spec:
          tolerations:
          - key: nvidia.com/gpu
            operator: Exists
            effect: NoSchedule
          containers:
          - name: ray-worker
            image: ghcr.io/qg-dist/qg-dist:0.1.0
            env:
            - name: RAY_AUTH_MODE
              value: token
            - name: RAY_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: qg-dist-ray-token
                  key: auth_token
            - name: QG_STORE
              value: s3://qg-dist/stores/city.zarr
            envFrom:
            - secretRef:
                name: qg-dist-s3
                optional: true
            resources:
              requests:
                cpu: '8'
                memory: 48Gi
                nvidia.com/gpu: '1'
              limits:
                cpu: '8'
                memory: 48Gi
                nvidia.com/gpu: '1'
            volumeMounts:
            - name: dshm
              mountPath: /dev/shm
          volumes:
          - name: dshm
            emptyDir:
              medium: Memory
              sizeLimit: 16Gi
