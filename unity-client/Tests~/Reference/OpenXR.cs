// Reference declarations of the OpenXR plugin members Vrgps.Unity uses, from the package
// source of com.unity.xr.openxr 1.14.0 (github.com/needle-mirror/com.unity.xr.openxr, tag
// 1.14.0): Runtime/OpenXRSpaceSettings.cs. CI only.
namespace UnityEngine.XR.OpenXR
{
    public partial class OpenXRSettings
    {
        public static void SetAllowRecentering(bool allowRecentering, float floorOffset = 1.5f) { }
        public static void RefreshRecenterSpace() { }
        public static bool AllowRecentering { get { throw null; } }
        public static float FloorOffset { get { throw null; } }
    }
}
