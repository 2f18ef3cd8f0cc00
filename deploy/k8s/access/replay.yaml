# The replay logs in as role replay: only its own secret is mounted, as /run/secrets/tat/credentials.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
spec:
  template:
    spec:
      containers:
        - name: replay
          env:
            - name: TAT_CREDENTIALS
              value: /run/secrets/tat/credentials
          volumeMounts:
            - name: access
              mountPath: /run/secrets/tat
              readOnly: true
      volumes:
        - name: access
          secret:
            secretName: tat-access
            items:
              - {key: replay.secret, path: credentials}
