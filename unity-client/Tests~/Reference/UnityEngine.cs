// Reference declarations of the UnityEngine members the Vrgps.Unity and Vrgps.Editor
// layers use, written from Unity's C# reference source for 6000.0
// (github.com/Unity-Technologies/UnityCsReference, branch 6000.0): the same namespaces,
// type kinds, names, signatures and enum values, no bodies. Only for compiling the layer
// under Mono in CI (unity-client/build.sh); Unity never sees this folder (it ends in ~).
// Every other public type name of the namespaces the layer imports is in Names.g.cs, so
// that a name clash (CS0104) fails here as it does in Unity.
using System;
using System.Collections;
using System.Collections.Generic;

namespace UnityEngine.Events
{
    // Runtime/Export/UnityEvent/UnityEvent.cs
    public delegate void UnityAction();
}

namespace UnityEngine
{
    // Runtime/Export/Scripting/UnityEngineObject.bindings.cs
    public partial class Object
    {
        public string name { get { throw null; } set { } }
        public static void Destroy(Object obj) { }
        public static implicit operator bool(Object exists) { throw null; }
        public static bool operator ==(Object x, Object y) { throw null; }
        public static bool operator !=(Object x, Object y) { throw null; }
        public override bool Equals(object other) { throw null; }
        public override int GetHashCode() { throw null; }
    }

    // Runtime/Export/Scripting/Component.bindings.cs
    public partial class Component : Object
    {
        public Transform transform { get { throw null; } }
        public GameObject gameObject { get { throw null; } }
        public T GetComponent<T>() { throw null; }
    }

    // Runtime/Export/Scripting/Behaviour.bindings.cs (Behaviour), MonoBehaviour.bindings.cs
    public class Behaviour : Component
    {
        public bool enabled { get { throw null; } set { } }
    }

    public class MonoBehaviour : Behaviour { }

    // Runtime/Export/Scripting/GameObject.bindings.cs
    public sealed partial class GameObject : Object
    {
        public GameObject(string name) { }
        public static GameObject CreatePrimitive(PrimitiveType type) { throw null; }
        public T GetComponent<T>() { throw null; }
        public T AddComponent<T>() where T : Component { throw null; }
        public Transform transform { get { throw null; } }
        public void SetActive(bool value) { }
        public bool activeSelf { get { throw null; } }
    }

    // Runtime/Export/BaseClass.cs
    public enum PrimitiveType { Sphere = 0, Capsule = 1, Cylinder = 2, Cube = 3, Plane = 4, Quad = 5 }

    // Runtime/Transform/ScriptBindings/Transform.bindings.cs
    public partial class Transform : Component, IEnumerable
    {
        public Vector3 position { get { throw null; } set { } }
        public Vector3 localPosition { get { throw null; } set { } }
        public Quaternion rotation { get { throw null; } set { } }
        public Quaternion localRotation { get { throw null; } set { } }
        public Vector3 localScale { get { throw null; } set { } }
        public Transform parent { get { throw null; } set { } }
        public void SetParent(Transform parent, bool worldPositionStays) { }
        public Vector3 TransformPoint(Vector3 position) { throw null; }
        public IEnumerator GetEnumerator() { throw null; }
    }

    // Runtime/Export/Math/Vector3.cs
    public partial struct Vector3 : IEquatable<Vector3>, IFormattable
    {
        public float x;
        public float y;
        public float z;
        public Vector3(float x, float y, float z) { this.x = x; this.y = y; this.z = z; }
        public static Vector3 one { get { throw null; } }
        public static Vector3 up { get { throw null; } }
        public static float Distance(Vector3 a, Vector3 b) { throw null; }
        public static Vector3 operator +(Vector3 a, Vector3 b) { throw null; }
        public static Vector3 operator -(Vector3 a, Vector3 b) { throw null; }
        public static Vector3 operator *(Vector3 a, float d) { throw null; }
        public static Vector3 operator *(float d, Vector3 a) { throw null; }
        public bool Equals(Vector3 other) { throw null; }
        public string ToString(string format, IFormatProvider formatProvider) { throw null; }
    }

    // Runtime/Export/Math/Quaternion.cs, Math.bindings.cs
    public partial struct Quaternion : IEquatable<Quaternion>, IFormattable
    {
        public float x;
        public float y;
        public float z;
        public float w;
        public static Quaternion LookRotation(Vector3 forward) { throw null; }
        public static Quaternion operator *(Quaternion lhs, Quaternion rhs) { throw null; }
        public static Vector3 operator *(Quaternion rotation, Vector3 point) { throw null; }
        public bool Equals(Quaternion other) { throw null; }
        public string ToString(string format, IFormatProvider formatProvider) { throw null; }
    }

    // Runtime/Export/Math/Pose.cs
    public partial struct Pose : IEquatable<Pose>
    {
        public Vector3 position;
        public Quaternion rotation;
        public Pose(Vector3 position, Quaternion rotation) { this.position = position; this.rotation = rotation; }
        public bool Equals(Pose other) { throw null; }
    }

    // Runtime/Export/Math/Mathf.cs
    public partial struct Mathf
    {
        public static float Clamp01(float value) { throw null; }
        public static int RoundToInt(float f) { throw null; }
    }

    // Runtime/Export/Graphics/Color.cs
    public struct Color : IEquatable<Color>, IFormattable
    {
        public float r;
        public float g;
        public float b;
        public float a;
        public Color(float r, float g, float b, float a) { this.r = r; this.g = g; this.b = b; this.a = a; }
        public Color(float r, float g, float b) { this.r = r; this.g = g; this.b = b; this.a = 1; }
        public static Color white { get { throw null; } }
        public static Color black { get { throw null; } }
        public bool Equals(Color other) { throw null; }
        public string ToString(string format, IFormatProvider formatProvider) { throw null; }
    }

    // Runtime/Export/Debug/Debug.bindings.cs
    public partial class Debug
    {
        public static void Log(object message) { }
        public static void LogWarning(object message) { }
    }

    // Runtime/Export/SystemInfo/SystemInfo.bindings.cs
    public enum BatteryStatus { Unknown = 0, Charging = 1, Discharging = 2, NotCharging = 3, Full = 4 }

    // Runtime/Export/Device/SystemInfo.cs (the public face of SystemInfo.bindings.cs)
    public static class SystemInfo
    {
        public static float batteryLevel { get { throw null; } }
        public static BatteryStatus batteryStatus { get { throw null; } }
        public static string deviceUniqueIdentifier { get { throw null; } }
    }

    // Runtime/Export/Device/Application.cs
    public partial class Application
    {
        public static string version { get { throw null; } }
        public static event UnityEngine.Events.UnityAction onBeforeRender { add { } remove { } }
    }

    // Runtime/Export/Time/Time.bindings.cs
    public class Time
    {
        public static float time { get { throw null; } }
    }

    // Runtime/Export/Camera/Camera.bindings.cs
    public sealed partial class Camera : Behaviour
    {
        public static Camera main { get { throw null; } }
    }

    // Runtime/Export/Shaders/Shader.bindings.cs, Material.bindings.cs
    public sealed partial class Shader : Object
    {
        public static Shader Find(string name) { throw null; }
    }

    public partial class Material : Object
    {
        public Material(Shader shader) { }
        public Color color { get { throw null; } set { } }
    }

    // Runtime/Export/Graphics/Renderer.bindings.cs, GraphicsRenderers.bindings.cs
    public partial class Renderer : Component
    {
        public Material material { get { throw null; } set { } }
        public bool enabled { get { throw null; } set { } }
    }

    public partial class MeshRenderer : Renderer { }

    public sealed partial class LineRenderer : Renderer
    {
        public float startWidth { get { throw null; } set { } }
        public float endWidth { get { throw null; } set { } }
        public int positionCount { get { throw null; } set { } }
        public void SetPosition(int index, Vector3 position) { }
    }

    // Modules/Physics/ScriptBindings/Collider.bindings.cs
    public partial class Collider : Component { }

    // Modules/Audio/Public/ScriptBindings/Audio.bindings.cs
    public class AudioBehaviour : Behaviour { }

    public sealed partial class AudioSource : AudioBehaviour
    {
        public float pitch { get { throw null; } set { } }
        public AudioClip clip { get { throw null; } set { } }
        public void Play() { }
    }

    public abstract class AudioResource : Object { }

    public sealed class AudioClip : AudioResource
    {
        public bool SetData(float[] data, int offsetSamples) { throw null; }
        public static AudioClip Create(string name, int lengthSamples, int channels, int frequency, bool stream) { throw null; }
    }

    // Modules/TextRendering/TextRendering.bindings.cs
    public enum TextAnchor
    {
        UpperLeft = 0, UpperCenter = 1, UpperRight = 2, MiddleLeft = 3, MiddleCenter = 4,
        MiddleRight = 5, LowerLeft = 6, LowerCenter = 7, LowerRight = 8
    }

    public sealed class Font : Object
    {
        public Material material { get { throw null; } set { } }
    }

    public sealed class TextMesh : Component
    {
        public string text { get { throw null; } set { } }
        public Font font { get { throw null; } set { } }
        public int fontSize { get { throw null; } set { } }
        public float characterSize { get { throw null; } set { } }
        public TextAnchor anchor { get { throw null; } set { } }
        public Color color { get { throw null; } set { } }
    }

    // Runtime/Export/Resources/Resources.bindings.cs
    public sealed partial class Resources
    {
        public static T GetBuiltinResource<T>(string path) where T : Object { throw null; }
    }

    // Runtime/Export/Attributes.cs (PropertyAttribute: Runtime/Export/PropertyAttribute.cs)
    public abstract class PropertyAttribute : Attribute { }

    public class HeaderAttribute : PropertyAttribute
    {
        public HeaderAttribute(string header) { }
    }

    public class TooltipAttribute : PropertyAttribute
    {
        public TooltipAttribute(string tooltip) { }
    }

    // Modules/Subsystems/ISubsystem.cs, ISubsystemDescriptor.cs, SubsystemManager.cs,
    // IntegratedSubsystem.bindings.cs, IntegratedSubsystemDescriptor.bindings.cs
    public interface ISubsystem
    {
        void Start();
        void Stop();
        void Destroy();
        bool running { get; }
    }

    public interface ISubsystemDescriptor
    {
        string id { get; }
        ISubsystem Create();
    }

    public static partial class SubsystemManager
    {
        public static void GetSubsystems<T>(List<T> subsystems) where T : ISubsystem { }
    }

    public class IntegratedSubsystem : ISubsystem
    {
        public void Start() { }
        public void Stop() { }
        public void Destroy() { }
        public bool running { get { throw null; } }
    }

    public partial class IntegratedSubsystem<TSubsystemDescriptor> : IntegratedSubsystem
        where TSubsystemDescriptor : ISubsystemDescriptor
    {
    }

    public abstract class IntegratedSubsystemDescriptor : ISubsystemDescriptor
    {
        public string id { get { throw null; } }
        public ISubsystem Create() { throw null; }
    }

    public class IntegratedSubsystemDescriptor<TSubsystem> : IntegratedSubsystemDescriptor
        where TSubsystem : IntegratedSubsystem
    {
    }
}

namespace UnityEngine.SubsystemsImplementation
{
    // Modules/Subsystems/SubsystemWithProvider.cs, SubsystemProvider.cs,
    // SubsystemDescriptorWithProvider.cs
    public abstract class SubsystemWithProvider : ISubsystem
    {
        public void Start() { }
        public void Stop() { }
        public void Destroy() { }
        public bool running { get { throw null; } }
    }

    public abstract class SubsystemWithProvider<TSubsystem, TSubsystemDescriptor, TProvider> : SubsystemWithProvider
        where TSubsystem : SubsystemWithProvider, new()
        where TSubsystemDescriptor : SubsystemDescriptorWithProvider
        where TProvider : SubsystemProvider<TSubsystem>
    {
    }

    public abstract class SubsystemProvider { }

    public abstract class SubsystemProvider<TSubsystem> : SubsystemProvider
        where TSubsystem : SubsystemWithProvider, new()
    {
    }

    public abstract class SubsystemDescriptorWithProvider : ISubsystemDescriptor
    {
        public string id { get { throw null; } set { } }
        public ISubsystem Create() { throw null; }
    }

    public class SubsystemDescriptorWithProvider<TSubsystem, TProvider> : SubsystemDescriptorWithProvider
        where TSubsystem : SubsystemWithProvider, new()
        where TProvider : SubsystemProvider<TSubsystem>
    {
    }
}

namespace UnityEngine.XR
{
    // Modules/XR/ScriptBindings/XRInput.bindings.cs
    public enum XRNode
    {
        LeftEye = 0, RightEye = 1, CenterEye = 2, Head = 3, LeftHand = 4, RightHand = 5,
        GameController = 6, TrackingReference = 7, HardwareTracker = 8
    }

    [Flags]
    public enum InputTrackingState : UInt32
    {
        None = 0, Position = 1 << 0, Rotation = 1 << 1, Velocity = 1 << 2,
        AngularVelocity = 1 << 3, Acceleration = 1 << 4, AngularAcceleration = 1 << 5,
        All = (1 << 6) - 1
    }

    public struct InputFeatureUsage<T> : IEquatable<InputFeatureUsage<T>>
    {
        public string name { get { throw null; } }
        public InputFeatureUsage(string usageName) { }
        public bool Equals(InputFeatureUsage<T> other) { throw null; }
    }

    public static class CommonUsages
    {
        public static InputFeatureUsage<bool> isTracked = new InputFeatureUsage<bool>("IsTracked");
        public static InputFeatureUsage<InputTrackingState> trackingState = new InputFeatureUsage<InputTrackingState>("TrackingState");
        public static InputFeatureUsage<Vector3> devicePosition = new InputFeatureUsage<Vector3>("DevicePosition");
        public static InputFeatureUsage<Quaternion> deviceRotation = new InputFeatureUsage<Quaternion>("DeviceRotation");
    }

    public struct InputDevice : IEquatable<InputDevice>
    {
        public bool isValid { get { throw null; } }
        public bool TryGetFeatureValue(InputFeatureUsage<bool> usage, out bool value) { throw null; }
        public bool TryGetFeatureValue(InputFeatureUsage<uint> usage, out uint value) { throw null; }
        public bool TryGetFeatureValue(InputFeatureUsage<float> usage, out float value) { throw null; }
        public bool TryGetFeatureValue(InputFeatureUsage<Vector2> usage, out Vector2 value) { throw null; }
        public bool TryGetFeatureValue(InputFeatureUsage<Vector3> usage, out Vector3 value) { throw null; }
        public bool TryGetFeatureValue(InputFeatureUsage<Quaternion> usage, out Quaternion value) { throw null; }
        public bool TryGetFeatureValue(InputFeatureUsage<InputTrackingState> usage, out InputTrackingState value) { throw null; }
        public bool Equals(InputDevice other) { throw null; }
    }

    public partial class InputDevices
    {
        public static InputDevice GetDeviceAtXRNode(XRNode node) { throw null; }
    }

    // Modules/XR/Subsystems/Input/XRInputSubsystem.bindings.cs, XRInputSubsystemDescriptor.bindings.cs
    [Flags]
    public enum TrackingOriginModeFlags
    {
        Unknown = 0, Device = 1, Floor = 2, TrackingReference = 4, Unbounded = 8
    }

    public class XRInputSubsystem : IntegratedSubsystem<XRInputSubsystemDescriptor>
    {
        public bool TrySetTrackingOriginMode(TrackingOriginModeFlags origin) { throw null; }
        public TrackingOriginModeFlags GetTrackingOriginMode() { throw null; }
        public event Action<XRInputSubsystem> trackingOriginUpdated { add { } remove { } }
    }

    public class XRInputSubsystemDescriptor : IntegratedSubsystemDescriptor<XRInputSubsystem> { }

    // Modules/XR/Subsystems/Display/XRDisplaySubsystem.bindings.cs, XRDisplaySubsystemDescriptor.bindings.cs
    public class XRDisplaySubsystem : IntegratedSubsystem<XRDisplaySubsystemDescriptor>
    {
        public bool TryGetDisplayRefreshRate(out float displayRefreshRate) { throw null; }
        public bool TryGetMotionToPhoton(out float motionToPhoton) { throw null; }
    }

    public class XRDisplaySubsystemDescriptor : IntegratedSubsystemDescriptor<XRDisplaySubsystem> { }
}
