// Moves the camera with the headset: its local pose (in the tracking space, the XR
// Origin's Camera Offset) is the centre eye's device pose, set in Update and again just
// before rendering (Application.onBeforeRender), as Unity's own tracked pose drivers do.
// Here so the sample scene needs neither the Input System nor the legacy input helpers.
using UnityEngine;
using UnityEngine.XR;

namespace Vrgps.Unity
{
    public sealed class HeadPoseDriver : MonoBehaviour
    {
        void OnEnable() { Application.onBeforeRender += Apply; }

        void OnDisable() { Application.onBeforeRender -= Apply; }

        void Update() { Apply(); }

        void Apply()
        {
            var device = InputDevices.GetDeviceAtXRNode(XRNode.CenterEye);
            if (!device.isValid) return;
            Vector3 position;
            Quaternion rotation;
            if (device.TryGetFeatureValue(CommonUsages.devicePosition, out position)) transform.localPosition = position;
            if (device.TryGetFeatureValue(CommonUsages.deviceRotation, out rotation)) transform.localRotation = rotation;
        }
    }
}
