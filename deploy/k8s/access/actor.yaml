# The actor logs in as role actor: only its own secret is mounted, as /run/secrets/tat/credentials.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
spec:
  template:
    spec:
      containers:
        - name: actor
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
              - {key: actor.secret, path: credentials}
