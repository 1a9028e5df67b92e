# An mpclab parameter sweep as a Kubernetes Indexed Job, and its merge.
#
#   kubectl apply -f assets/cluster/sweep-job.yaml
#   kubectl wait --for=condition=complete job/mpclab-sweep --timeout=24h
#   kubectl patch job mpclab-merge --type=merge -p '{"spec":{"suspend":false}}'
#   kubectl wait --for=condition=complete job/mpclab-merge --timeout=1h
#
# Pod i of the sweep gets JOB_COMPLETION_INDEX=i (0-based) from Kubernetes and
# runs shard i+1 of --shards, which must equal completions. A pod that fails
# is retried (backoffLimit) and skips the cells that are complete. The merge
# Job is created suspended and started by the patch above once the sweep is
# complete. The image needs the mpclab binary on PATH (e.g. a Debian image
# with target/release/mpclab copied to /usr/local/bin); the volume must be
# mountable by all pods at once (ReadWriteMany).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: mpclab-sweep
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 1Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: mpclab-sweep
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 8
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: sweep
          image: mpclab:latest
          command: ["mpclab", "sweep",
                    "--plant", "sine,shifted-sine", "--sigma", "0.1:0.5:0.1",
                    "--a", "1,2,4", "--horizon", "3,5",
                    "--controllers", "init,spline,dp11,static,opt", "--runs", "500",
                    "--shards", "4", "--out", "/data/sweep"]
          resources:
            requests:
              cpu: "2"
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: mpclab-sweep
---
apiVersion: batch/v1
kind: Job
metadata:
  name: mpclab-merge
spec:
  suspend: true
  completions: 1
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: mpclab:latest
          command: ["mpclab", "merge", "/data/sweep", "--out", "/data/merged"]
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: mpclab-sweep
