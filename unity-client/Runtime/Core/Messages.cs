// The protocol's messages as plain C# (docs/protocol.md). Positions and rotations are in
// the Unity world frame, exactly as Unity reports them; the server converts frames.
namespace Vrgps.Core
{
    /// <summary>Message type ids.</summary>
    public enum MessageType : ushort
    {
        Hello = 0x0001,
        HeadsetPose = 0x0002,
        Hands = 0x0003,
        VirtualPoint = 0x0004,
        SessionControl = 0x0005,
        ClockPing = 0x0006,
        ClockPong = 0x0007,
        Status = 0x0008,
        CameraInfo = 0x0101,
        RgbdFrame = 0x0102,
        Ack = 0x0201,
        RecordingState = 0x0202,
        Reject = 0x0203,
    }

    public enum TrackingOrigin : byte { Device = 0, Floor = 1, Stage = 2 }

    public enum Handedness : byte { Left = 0, Right = 1 }

    public enum TrackingState : byte { NotTracked = 0, Limited = 1, Tracked = 2 }

    public enum AxisPoint : byte { Q1 = 1, Q2 = 2 }

    public enum PointAction : byte { Placed = 0, Moved = 1, Removed = 2 }

    public enum PartClass : byte { Lid = 0, LidThin = 1, LidBook = 2, Handle = 3, Door = 4, Drawer = 5 }

    public enum Command : byte { SelectObject = 0, SetView = 1, StartRecording = 2, StopRecording = 3, DiscardLastTake = 4 }

    public enum RecState : byte { Idle = 0, Armed = 1, Recording = 2, Finishing = 3 }

    public enum DistortionModel : byte { None = 0, BrownConrady = 1, InverseBrownConrady = 2, ModifiedBrownConrady = 3 }

    public enum TimeSource : byte { SensorMidExposure = 0, GlobalTime = 1, HostArrival = 2 }

    public enum ColourEncoding : byte { Rgb8 = 1, Jpeg = 2 }

    public enum DepthEncoding : byte { Z16 = 1 }

    /// <summary>Three floats: x, y, z.</summary>
    public struct Vec3
    {
        public float X, Y, Z;

        public Vec3(float x, float y, float z) { X = x; Y = y; Z = z; }
    }

    /// <summary>A quaternion, x y z w.</summary>
    public struct Quat
    {
        public float X, Y, Z, W;

        public Quat(float x, float y, float z, float w) { X = x; Y = y; Z = z; W = w; }

        public static readonly Quat Identity = new Quat(0, 0, 0, 1);

        /// <summary>This rotation with unit norm (identity for a zero quaternion).</summary>
        public Quat Normalised()
        {
            double n = System.Math.Sqrt((double)X * X + (double)Y * Y + (double)Z * Z + (double)W * W);
            if (n < 1e-9) return Identity;
            return new Quat((float)(X / n), (float)(Y / n), (float)(Z / n), (float)(W / n));
        }
    }

    /// <summary>Any protocol message.</summary>
    public abstract class Message
    {
        public abstract MessageType Type { get; }
    }

    public sealed class Hello : Message
    {
        public override MessageType Type { get { return MessageType.Hello; } }
        public ushort ProtocolVersion = Wire.Version;
        public string DeviceId = "";
        public string AppVersion = "";
        public TrackingOrigin TrackingOrigin = TrackingOrigin.Stage;
        public Handedness InteractingHand = Handedness.Right;
    }

    public sealed class HeadsetPose : Message
    {
        public override MessageType Type { get { return MessageType.HeadsetPose; } }
        public long HeadsetNs;
        public uint Seq;
        public Vec3 Position;
        public Quat Rotation = Quat.Identity;
        public TrackingState Tracking = TrackingState.Tracked;
        public bool Recording;
    }

    /// <summary>Joint flags (OpenXR XrSpaceLocationFlags).</summary>
    public static class JointFlags
    {
        public const byte PositionValid = 1, OrientationValid = 2, PositionTracked = 4, OrientationTracked = 8;
        public const byte All = 15;
    }

    public struct Joint
    {
        public Vec3 Position;
        public Quat Rotation;
        public float RadiusM;
        public byte Flags;
    }

    /// <summary>One hand: 26 joints in OpenXR order.</summary>
    public sealed class Hand
    {
        public const int JointCount = 26;
        public const int Palm = 0, Wrist = 1, ThumbTip = 5, IndexTip = 10;
        public bool Tracked;
        public float Confidence;
        public float PinchStrength;
        public Joint[] Joints = new Joint[JointCount];
    }

    public sealed class Hands : Message
    {
        public override MessageType Type { get { return MessageType.Hands; } }
        public long HeadsetNs;
        public uint Seq;
        public Hand Left = new Hand();
        public Hand Right = new Hand();
    }

    public sealed class VirtualPoint : Message
    {
        public override MessageType Type { get { return MessageType.VirtualPoint; } }
        public long HeadsetNs;
        public AxisPoint Point;
        public PointAction Action;
        public Vec3 Position;
    }

    public sealed class SessionControl : Message
    {
        public override MessageType Type { get { return MessageType.SessionControl; } }
        public long HeadsetNs;
        public uint RequestId;
        public Command Command;
        /// <summary>For SelectObject.</summary>
        public string ObjectId = "";
        /// <summary>For SelectObject.</summary>
        public PartClass PartClass;
        /// <summary>For SetView.</summary>
        public ushort ViewIndex;
    }

    public sealed class ClockPing : Message
    {
        public override MessageType Type { get { return MessageType.ClockPing; } }
        public uint Seq;
        public long T1HeadsetNs;
    }

    public sealed class ClockPong : Message
    {
        public override MessageType Type { get { return MessageType.ClockPong; } }
        public uint Seq;
        public long T1HeadsetNs, T2HostNs, T3HostNs, T4HeadsetNs;
    }

    public sealed class Status : Message
    {
        public override MessageType Type { get { return MessageType.Status; } }
        public long HeadsetNs;
        /// <summary>0..1, or −1 when unknown.</summary>
        public float BatteryLevel = -1;
        public bool Charging;
        public bool TrackingLost;
        public uint RecentreCount;
    }

    public sealed class Intrinsics
    {
        public ushort Width, Height;
        public float Fx, Fy, Cx, Cy;
        public DistortionModel Model;
        public float[] Coeffs = new float[5];
    }

    public sealed class CameraInfo : Message
    {
        public override MessageType Type { get { return MessageType.CameraInfo; } }
        public long HostNs;
        public string Serial = "", Model = "", Firmware = "";
        public ushort Fps;
        public Intrinsics Colour = new Intrinsics(), Depth = new Intrinsics();
        public float DepthScaleM;
        /// <summary>colour_from_depth rotation, row-major.</summary>
        public float[] Rotation = new float[9];
        public Vec3 TranslationM;
        public TimeSource TimeSource;
    }

    public sealed class RgbdFrame : Message
    {
        public override MessageType Type { get { return MessageType.RgbdFrame; } }
        public long HostNs;
        public double SensorTimestampUs;
        public ulong ColourFrameNumber, DepthFrameNumber;
        public ColourEncoding ColourEncoding;
        public ushort ColourWidth, ColourHeight;
        public byte[] ColourData = new byte[0];
        public DepthEncoding DepthEncoding = DepthEncoding.Z16;
        public ushort DepthWidth, DepthHeight;
        public bool AlignedToColour;
        public byte[] DepthData = new byte[0];
    }

    public sealed class Ack : Message
    {
        public override MessageType Type { get { return MessageType.Ack; } }
        public uint RequestId;
    }

    public sealed class RecordingState : Message
    {
        public override MessageType Type { get { return MessageType.RecordingState; } }
        public long HostNs;
        public RecState State;
        public uint TakeCount;
        public string EpisodeId = "";
    }

    public sealed class Reject : Message
    {
        public override MessageType Type { get { return MessageType.Reject; } }
        public uint RequestId;
        public ushort RejectedType;
        public RejectCode Code;
        public string Reason = "";
    }
}
