# curate as a Kubernetes Indexed Job: completions = shards, each pod takes its shard from
# JOB_COMPLETION_INDEX (set by Kubernetes) and CURATE_SHARD_COUNT (set below to the same
# number as `completions`). All pods share one ReadWriteMany volume for --out; a pod that
# fails is replaced with the same index and skips what is already done.
apiVersion: batch/v1
kind: Job
metadata:
  name: curate
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 8
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: curate
          image: registry.example.com/curate:latest   # curate + onnxruntime-gpu + the models
          args:
            - run
            - --input=/data/realsee3d
            - --out=/work
            - --config=/app/configs/paper.toml
            - --log
            - --set=runtime.providers=["cuda", "cpu"]
            - --set=verify.base_url=["http://vlm-0.vlm:8000/v1", "http://vlm-1.vlm:8000/v1"]
          env:
            - name: CURATE_SHARD_COUNT
              value: "16"                          # = completions
            - name: ORT_DYLIB_PATH
              value: /opt/venv/lib/python3.11/site-packages/onnxruntime/capi/libonnxruntime.so.1.31.1
          resources:
            limits:
              nvidia.com/gpu: 1
          volumeMounts:
            - { name: data, mountPath: /data, readOnly: true }
            - { name: work, mountPath: /work }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: panoramas }
        - name: work
          persistentVolumeClaim: { claimName: curate-work }   # ReadWriteMany
