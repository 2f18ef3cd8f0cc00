# The router applies /run/secrets/tat/acl.json and checks passwords against .../users.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
spec:
  template:
    spec:
      containers:
        - name: router
          args: ["router", "--listen", "tcp/0.0.0.0:7447", "--access", "/run/secrets/tat"]
          volumeMounts:
            - name: access
              mountPath: /run/secrets/tat
              readOnly: true
      volumes:
        - name: access
          secret:
            secretName: tat-access
            items:
              - {key: acl.json, path: acl.json}
              - {key: users, path: users}
