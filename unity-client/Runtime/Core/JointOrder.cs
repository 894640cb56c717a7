// Unity XR Hands numbers joints differently from OpenXR (and the protocol): its
// XRHandJointID has Invalid = 0, then Wrist = 1, Palm = 2, then the fingers in OpenXR's
// order. The protocol wants OpenXR's: Palm = 0, Wrist = 1, then the fingers.
namespace Vrgps.Core
{
    public static class JointOrder
    {
        /// <summary>The XRHandJointID value (as an int) of protocol joint <paramref name="openXrIndex"/> (0–25).</summary>
        public static int UnityIdOf(int openXrIndex)
        {
            if (openXrIndex == 0) return 2;
            if (openXrIndex == 1) return 1;
            return openXrIndex + 1;
        }

        /// <summary>The protocol index of XRHandJointID <paramref name="unityId"/>, or −1 for
        /// Invalid and out-of-range values.</summary>
        public static int OpenXrIndexOf(int unityId)
        {
            if (unityId == 1) return 1;
            if (unityId == 2) return 0;
            if (unityId >= 3 && unityId <= 26) return unityId - 1;
            return -1;
        }
    }
}
